"""Extended ABSMC with adaptive bias estimates (absmc-bias): a controller beside the paper's.

The paper's extended law (eqs. 32-38, controllers/absmc.py) explains everything its model
lacks by rho * w (w = q_dot for position, q_dot|q_dot| for attitude). A disturbance with a
constant part (or drag on the airspeed in a steady wind, kf (v - w_wind) / m) is an offset
that rho * w cannot represent, so rho turns into a fast disturbance absorber and swings
between its bounds. This law adds one adaptive bias b_hat per axis, derived from the same
Lyapunov argument (docs/paper.md, "A bias estimate beside the drag estimate"):

    S = c0 e + e_dot
    position  v_i = nu_i + rho_i q_dot_i - b_hat_i
    attitude  u_j = I_j (nu_j - f_j^0 + rho_j w_j - b_hat_j)
    nu = -e - c0 e_dot + q_dd_d - c1_hat sw(S)                        (as eqs. 26, 28, 31)

With d = b + d~ (b its constant part), rho~ = rho - k/m and b~ = b_hat - b,
S_dot = -e - c1_hat sw(S) + rho~ w - b~ + d~; adding b~^2 / (2 gamma_b) to V4 (eq. 37) gives

    drho/dt   = -gamma S w       (eqs. 33, 38, unchanged)
    db_hat/dt = +gamma_b S

On a trajectory whose velocity turns (the helix) a bias stays put while rho w does not, so the
two are told apart and both converge. Departure 7 applies to b_hat as to the other estimates:
projected onto [-b_max, b_max], and frozen while thrust, tilt, yaw or a rotor is saturated.
b_hat starts at zero. The law is absmc-ext's compiled kernel (controllers/absmc.py) with its
bias option on; everything else (thrust and angles, command filter, omega_r, the rate
setpoint, the non-finite policy) is the extended ABSMC's.
"""
from __future__ import annotations

from dataclasses import dataclass
from math import isfinite

from .absmc import ABSMC, B_BIAS, AbsmcExtGains


@dataclass(frozen=True, slots=True)
class AbsmcBiasGains(AbsmcExtGains):
    """AbsmcExtGains plus the bias adaptation, per axis.

    gamma_b_pos_1_s2: rate of db_hat/dt = gamma_b S for position (b_hat [m/s^2], S [m/s]);
    gamma_b_att_1_s2: for attitude (b_hat [rad/s^2], S [rad/s]). bias_max_*: the projection
    bounds, b_hat in [-bias_max, bias_max]. filter_read_at: where in the control period the
    attitude layer reads the command filter (phi_d, theta_d and their derivatives), as a
    fraction of dt. The paper's laws read it at the end of the period (1.0) while the state is
    at its start and the command is then held over the period; that half-sample lead puts a
    term in phase with the rates into S, which the attitude rho learns as drag. 0.5, the middle
    of the hold, removes it (docs/paper.md, section 9).
    """

    gamma_att_s2_rad4: tuple = (20.0, 20.0, 1.0)  # absmc-ext's is (1, 1, 1): configs/controllers.toml
    gamma_b_pos_1_s2: tuple = (60.0, 60.0, 10.0)
    gamma_b_att_1_s2: tuple = (0.0, 0.0, 0.0)
    bias_max_pos_m_s2: tuple = (1.2, 1.2, 3.0)
    bias_max_att_rad_s2: tuple = (5.0, 5.0, 1.0)
    filter_read_at: float = 0.5

    def __post_init__(self):
        AbsmcExtGains.__post_init__(self)
        f = self.filter_read_at
        if not (isinstance(f, (int, float)) and isfinite(f) and 0.0 < f <= 1.0):
            raise ValueError(f"filter_read_at must be in (0, 1] (a fraction of the control "
                             f"period: 1 the end, as the paper's laws; 0.5 the middle), not {f!r}")
        for n in ("gamma_b_pos_1_s2", "gamma_b_att_1_s2", "bias_max_pos_m_s2", "bias_max_att_rad_s2"):
            v = getattr(self, n)
            if not (len(v) == 3 and all(isinstance(x, (int, float)) and isfinite(x) and x >= 0.0
                                        for x in v)):
                raise ValueError(f"{n} must be three non-negative finite numbers, not {v!r}")


class ABSMCBias(ABSMC):
    """Extended ABSMC with an adaptive bias per axis (module docstring): the family's one
    compiled law (controllers.absmc.absmc_law) with its bias option on."""

    name = "absmc-bias"
    _gains_cls = AbsmcBiasGains
    _extended = True
    _bias = True

    @property
    def bias(self) -> tuple:
        """The bias estimates b_hat [m/s^2 x3, rad/s^2 x3]."""
        return tuple(self._mem[B_BIAS:B_BIAS + 6].tolist())
