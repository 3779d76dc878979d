"""absmc-bias with robust adaptive laws for every estimate (absmc-robust): a controller beside
the paper's, not a reproduction.

The adaptive laws of absmc-ext and absmc-bias (eqs. 27, 33, 38 and section 9's bias law) are
pure integrators of the sliding variable S: whatever S is not explained by the model is
learnt, without end. Three things break that in the wide study (docs/sweeps.md): under tanh
and noise |S| never reaches zero, so c1_hat (eq. 27) only grows, to its bound; where the
attitude loop is slow (heavy angular drag, delay) its lag is read by the position layer as a
disturbance, and the estimates wind up until they sit on their bounds, raising the loop gain
until it limit-cycles. This law keeps absmc-bias's structure (the extended ABSMC plus a bias
per axis, filter read in mid period) and replaces each derivative, per axis, by

    D(S) = sign(S) max(|S| - delta, 0)                                (dead zone, width delta)
    dc1_hat/dt = r ( |D(S)| - sigma (c1_hat - c1_0) )                 (eq. 27, sigma-modified)
    drho/dt    = -gamma D(S) w - lambda_rho (rho - rho_0)             (eqs. 33, 38, leakage)
    db_hat/dt  = gamma_b D(S) - lambda_b b_hat                        (section 9, leakage)

the sigma-modification of Ioannou and Kokotovic (leakage towards a nominal value: c1_0 =
c1_init, rho_0 = the model's drag, b = 0) with a dead zone (Peterson and Narendra) sized from
the measurement noise: an S that noise alone can make teaches nothing. docs/paper.md, section
10, derives it beside the paper's proof: V's derivative is negative outside a residual set
whose size grows with the leakage and delta (uniform ultimate boundedness instead of S -> 0),
and each estimate's distance from its nominal value is bounded by the leaky integral of its
forcing (tests/test_absmc_robust.py checks it at every tick); the projection bounds stay, and
are what acts for b_hat in a steady wind and for the attitude rho above ~14x the assumed drag.
What it gives up: a constant disturbance b leaves S at lambda_b b / gamma_b rather than zero,
and c1_hat no longer grows to whatever the disturbance asks.

Three gains differ from absmc-bias's (configs/controllers.toml [absmc-robust] says why): the
attitude layer's switching gain and boundary layer (the same c1 / eps inside the layer, four
times the moment outside it, so that under heavy angular drag the attitude loop keeps the
authority the vehicle has), the position switching gain's resting value and bound (c1_0 0.9
and 1.8 m/s^2, not 0.6 and 4) and no position drag estimate (gamma_pos = 0: rho q_dot feeds the measured velocity back, which
undamped the position loop where the attitude lags). The family's compiled law
(controllers.absmc.absmc_law, bias option on) runs unchanged and only the derivatives it
leaves for the next step are replaced; the freeze while saturated and the non-finite policy
are its own.
"""
from __future__ import annotations

from dataclasses import dataclass
from math import isfinite

from numba import njit

from .absmc import (A_END, A_GB, A_NGAM, A_R, B_ADAPT, B_BIAS, B_BIASDOT, B_C1, B_C1DOT, B_RHO,
                    B_RHODOT, absmc_law)
from .absmc_bias import ABSMCBias, AbsmcBiasGains
from .kernel import DT_MAX_S, I_ERATE, I_VEL, O_SLIDING, OK, command_tuple, load_inputs, split
from .layout import Layout

_ROBUST = ("sigma_pos_s", "sigma_att_s", "deadzone_pos_m_s", "deadzone_att_rad_s",
           "leak_rho_pos_1_s", "leak_rho_att_1_s", "leak_b_pos_1_s", "leak_b_att_1_s")


@dataclass(frozen=True, slots=True)
class AbsmcRobustGains(AbsmcBiasGains):
    """AbsmcBiasGains plus the robust laws, per axis (x, y, z, then phi, theta, psi):
    sigma_* [s]: the leakage of c1_hat (the units of |S| over those of c1_hat); deadzone_*:
    delta, in the units of S ([m/s], [rad/s]); leak_rho_*, leak_b_* [1/s]: the rates at which
    rho returns to the model's value and b_hat to zero when S teaches nothing. c1_0 is c1_init.
    Defaults: configs/controllers.toml [absmc-robust] (a test checks they agree)."""

    c1_init_pos_m_s2: tuple = (0.9, 0.9, 0.9)
    c1_max_pos_m_s2: tuple = (1.8, 1.8, 1.8)
    c1_init_att_rad_s2: tuple = (120.0, 120.0, 1.0)
    c1_max_att_rad_s2: tuple = (160.0, 160.0, 3.0)
    eps_att_rad_s: tuple = (8.0, 8.0, 0.1)
    gamma_pos_1_m2: tuple = (0.0, 0.0, 0.0)
    gamma_b_pos_1_s2: tuple = (60.0, 60.0, 10.0)
    sigma_pos_s: tuple = (0.01, 0.01, 0.01)
    sigma_att_s: tuple = (0.2, 0.2, 0.2)
    deadzone_pos_m_s: tuple = (0.02, 0.02, 0.02)
    deadzone_att_rad_s: tuple = (0.2, 0.2, 0.08)
    leak_rho_pos_1_s: tuple = (0.1, 0.1, 0.1)
    leak_rho_att_1_s: tuple = (0.1, 0.1, 0.1)
    leak_b_pos_1_s: tuple = (0.01, 0.01, 0.01)
    leak_b_att_1_s: tuple = (0.1, 0.1, 0.1)

    def __post_init__(self):
        AbsmcBiasGains.__post_init__(self)
        for n in _ROBUST:
            v = getattr(self, n)
            if not (len(v) == 3 and all(isinstance(x, (int, float)) and isfinite(x) and x >= 0.0
                                        for x in v)):
                raise ValueError(f"{n} must be three non-negative finite numbers, not {v!r}")
        # a forward-Euler step of a leakage must not overshoot the nominal value
        for r, s in zip(self.r_pos_1_s2 + self.r_att_1_s2, self.sigma_pos_s + self.sigma_att_s):
            if r * s * DT_MAX_S > 1.0:
                raise ValueError(f"r x sigma must be at most {1.0 / DT_MAX_S:g} 1/s "
                                 f"(a control period of up to {DT_MAX_S} s), not {r * s!r}")
        for n in _ROBUST[4:]:
            if max(getattr(self, n)) * DT_MAX_S > 1.0:
                raise ValueError(f"{n} must be at most {1.0 / DT_MAX_S:g} 1/s (a control period "
                                 f"of up to {DT_MAX_S} s), not {getattr(self, n)!r}")


# the robust laws' gains, after the adaptive family's block (controllers.absmc.GAINS)
ROBUST = Layout("g absmc-robust", (("sigma", 6), ("deadzone", 6), ("c1_0", 6), ("leak_rho", 6),
                                   ("rho_0", 6), ("leak_b", 6)), start=A_END)
R_SIG, R_DZ, R_C10 = ROBUST["sigma"], ROBUST["deadzone"], ROBUST["c1_0"]
R_LRHO, R_RHO0, R_LB = ROBUST["leak_rho"], ROBUST["rho_0"], ROBUST["leak_b"]


@njit(cache=True)
def absmc_robust_law(inp, dt, g, mem, out):
    """One absmc-robust step (controllers.kernel arrays, absmc-bias's layout plus ROBUST): the
    family's law with the bias option, then the derivatives it left for the next step (its
    estimate_derivatives hook) replaced by the dead-zoned, leaky ones of the module docstring."""
    code = absmc_law(inp, dt, g, mem, out)
    if code != OK or mem[B_ADAPT] == 0.0:  # held, or saturated (adaptation frozen)
        return code
    for i in range(6):
        s = out[O_SLIDING + i]
        a = abs(s) - g[R_DZ + i]
        d = 0.0 if a <= 0.0 else (a if s > 0.0 else -a)
        # the family's regressors: q_dot for position, q_dot |q_dot| for attitude
        w = inp[I_VEL + i] if i < 3 else inp[I_ERATE + i - 3] * abs(inp[I_ERATE + i - 3])
        mem[B_C1DOT + i] = g[A_R + i] * (abs(d) - g[R_SIG + i] * (mem[B_C1 + i] - g[R_C10 + i]))
        mem[B_RHODOT + i] = (g[A_NGAM + i] * s * w
                             - g[R_LRHO + i] * (mem[B_RHO + i] - g[R_RHO0 + i]))
        mem[B_BIASDOT + i] = g[A_GB + i] * s - g[R_LB + i] * mem[B_BIAS + i]
    return code


@njit(cache=True)
def absmc_robust_call(pos, vel, euler, euler_rate, pos_d, vel_d, acc_d, yaw_d, yaw_rate_d,
                      yaw_acc_d, dt, buf, n_g, n_mem):
    """absmc_robust_law from Python (as controllers.absmc.absmc_call)."""
    g, mem, scr, out = split(buf, n_g, n_mem)
    load_inputs(scr, pos, vel, euler, euler_rate, pos_d, vel_d, acc_d, yaw_d, yaw_rate_d, yaw_acc_d)
    return command_tuple(absmc_robust_law(scr, dt, g, mem, out), out)


class ABSMCRobust(ABSMCBias):
    """absmc-bias with dead-zoned, leaky adaptive laws (module docstring)."""

    name = "absmc-robust"
    _gains_cls = AbsmcRobustGains
    _law = staticmethod(absmc_robust_law)  # the compiled law the offline engine flies
    _call = staticmethod(absmc_robust_call)

    def _rho_0(self, g: AbsmcRobustGains) -> list:
        """What rho leaks towards: the model's drag, inside the bounds (rho's initial value)."""
        raw = self.model.drag_over_mass() + self.model.drag_over_inertia()
        lo = (g.rho_min_pos_1_s,) * 3 + (g.rho_min_att_1_rad,) * 3
        hi = (g.rho_max_pos_1_s,) * 3 + (g.rho_max_att_1_rad,) * 3
        return [max(a, min(v, b)) for v, a, b in zip(raw, lo, hi)]

    def _law_gains(self, g: AbsmcRobustGains) -> list:
        return ABSMCBias._law_gains(self, g) + ROBUST.pack(
            sigma=g.sigma_pos_s + g.sigma_att_s, deadzone=g.deadzone_pos_m_s + g.deadzone_att_rad_s,
            c1_0=g.c1_init_pos_m_s2 + g.c1_init_att_rad_s2,
            leak_rho=g.leak_rho_pos_1_s + g.leak_rho_att_1_s, rho_0=self._rho_0(g),
            leak_b=g.leak_b_pos_1_s + g.leak_b_att_1_s)
