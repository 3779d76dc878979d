"""Extended ABSMC with a robust adaptive law for the switching gain (absmc-robust): a controller
beside the paper's, not a reproduction.

The paper's gain law, eq. 27, dc1_hat/dt = r |S|, only ever grows under tanh (S never reaches
zero) and under measurement noise (|S| > 0 on average even at perfect tracking): the estimate
ends at its projection bound c1_max, and the bound, not the law, sets the gain. This law keeps
the extended ABSMC (eqs. 26-38, controllers/absmc.py) and replaces eq. 27 per axis by

    dc1_hat/dt = r ( D(|S|) - sigma (c1_hat - c1_0) ),     D(s) = max(s - delta, 0)

the sigma-modification of Ioannou and Kokotovic (leakage on the estimate, towards the nominal
gain c1_0 = c1_init rather than zero: inside the boundary layer c1_hat / eps is the law's
second feedback gain, and with it at zero the attitude error would decay at about 1 / c0)
with a dead zone of
width delta on |S| (Peterson and Narendra), sized from the measurement noise: |S| below delta
is indistinguishable from noise and teaches nothing. docs/paper.md, section 10, derives it beside
the paper's proof: with it V3's derivative is negative outside a residual set whose size grows
with sigma and delta (uniform ultimate boundedness instead of the asymptotic convergence of
S), and c1_hat stays in [c1_0, c1_0 + sup D(|S|) / sigma], near c1_0 + mean D(|S|) / sigma,
instead of drifting to the bound. Every
estimate stays bounded by the law itself; the projection (departure 7) stays as a last guard
and no longer acts in flight. rho (eqs. 33, 38) and the rest are absmc-ext's, so are the
freeze while saturated and the non-finite policy: the compiled absmc law runs unchanged and
only the derivative it leaves for the next step is replaced.
"""
from __future__ import annotations

from dataclasses import dataclass
from math import isfinite

from numba import njit

from .absmc import A_END, A_R, ABSMC, B_ADAPT, B_C1, B_C1DOT, AbsmcExtGains, absmc_law
from .kernel import DT_MAX_S, O_SLIDING, OK, command_tuple, load_inputs, split


@dataclass(frozen=True, slots=True)
class AbsmcRobustGains(AbsmcExtGains):
    """AbsmcExtGains plus the robust gain law, per axis (x, y, z, then phi, theta, psi):
    sigma_* [s]: the leakage (the units of |S| over those of c1_hat: [m/s] / [m/s^2], likewise
    attitude); deadzone_*: delta, in the units of S ([m/s], [rad/s]). c1_0 is c1_init."""

    sigma_pos_s: tuple = (0.01, 0.01, 0.01)
    sigma_att_s: tuple = (0.2, 0.2, 0.2)
    deadzone_pos_m_s: tuple = (0.02, 0.02, 0.02)
    deadzone_att_rad_s: tuple = (0.2, 0.2, 0.08)

    def __post_init__(self):
        AbsmcExtGains.__post_init__(self)
        for n in ("sigma_pos_s", "sigma_att_s", "deadzone_pos_m_s", "deadzone_att_rad_s"):
            v = getattr(self, n)
            if not (len(v) == 3 and all(isinstance(x, (int, float)) and isfinite(x) and x >= 0.0
                                        for x in v)):
                raise ValueError(f"{n} must be three non-negative finite numbers, not {v!r}")
        # a forward-Euler step of the leakage must not overshoot zero: r sigma dt <= 1
        for r, s in zip(self.r_pos_1_s2 + self.r_att_1_s2, self.sigma_pos_s + self.sigma_att_s):
            if r * s * DT_MAX_S > 1.0:
                raise ValueError(f"r x sigma must be at most {1.0 / DT_MAX_S:g} 1/s "
                                 f"(a control period of up to {DT_MAX_S} s), not {r * s!r}")


# gains after the adaptive family's block (controllers.absmc.GAINS): sigma[6], delta[6], c1_0[6]
R_SIG = A_END
R_DZ = R_SIG + 6
R_C10 = R_DZ + 6


@njit(cache=True)
def absmc_robust_law(inp, dt, g, mem, out):
    """One absmc-robust step (controllers.kernel arrays, absmc-ext's layout plus sigma and
    delta): absmc_law, then the derivative of c1_hat it left for the next step replaced by
    r (D(|S|) - sigma (c1_hat - c1_0))."""
    code = absmc_law(inp, dt, g, mem, out)
    if code != OK or mem[B_ADAPT] == 0.0:  # held, or saturated (adaptation frozen)
        return code
    for i in range(6):
        s = abs(out[O_SLIDING + i]) - g[R_DZ + i]
        mem[B_C1DOT + i] = g[A_R + i] * ((s if s > 0.0 else 0.0)
                                         - g[R_SIG + i] * (mem[B_C1 + i] - g[R_C10 + i]))
    return code


@njit(cache=True)
def absmc_robust_call(pos, vel, euler, euler_rate, pos_d, vel_d, acc_d, yaw_d, yaw_rate_d,
                      yaw_acc_d, dt, buf, n_g, n_mem):
    """absmc_robust_law from Python (as controllers.absmc.absmc_call)."""
    g, mem, scr, out = split(buf, n_g, n_mem)
    load_inputs(scr, pos, vel, euler, euler_rate, pos_d, vel_d, acc_d, yaw_d, yaw_rate_d, yaw_acc_d)
    return command_tuple(absmc_robust_law(scr, dt, g, mem, out), out)


class ABSMCRobust(ABSMC):
    """Extended ABSMC with the sigma-modified, dead-zoned gain law (module docstring)."""

    name = "absmc-robust"
    _gains_cls = AbsmcRobustGains
    _extended = True
    _law = staticmethod(absmc_robust_law)  # the compiled law the offline engine flies
    _call = staticmethod(absmc_robust_call)

    def _law_gains(self, g: AbsmcRobustGains) -> list:
        return (ABSMC._law_gains(self, g) + [*g.sigma_pos_s, *g.sigma_att_s]
                + [*g.deadzone_pos_m_s, *g.deadzone_att_rad_s]
                + [*g.c1_init_pos_m_s2, *g.c1_init_att_rad_s2])
