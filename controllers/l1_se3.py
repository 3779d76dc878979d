"""L1 adaptive augmentation of the geometric controller (l1-se3), as in Z. Wu, S. Cheng, P. Zhao,
A. Gahlawat, K. A. Ackerman, A. Lakshmanan, C. Yang, J. Yu and N. Hovakimyan, "L1Quad: L1
adaptive augmentation of geometric control for agile quadrotors with performance guarantees"
(2023), and N. Hovakimyan and C. Cao, "L1 Adaptive Control Theory" (SIAM 2010), section 3.3
(the piecewise-constant adaptation law). Not the paper this project reproduces: a baseline
beside it. The baseline is controllers/se3.py (Lee et al.), unchanged.

The uncertain model, in the velocities the vehicle measures (world NWU velocity v, FLU body
rates W = W(eta) eta_dot), with x = (v, W):

    x_dot = f(x, u) + sigma(t)

f is the model's acceleration for the command sent (se3's `O_ACC`: (u1 / m) R e3 - g e3 -
(kf / m) v, and the body angular acceleration eq. 8 gives for the moments), sigma the unknown
rest [m/s^2 world x3, rad/s^2 body x3]. Per sample k (Ts the control period):

    state predictor   xh_dot = f(x, u) + sigma_h + As (xh - x),  As = -a I  (Hurwitz, diagonal)
    adaptation        sigma_h(k) = -Phi^-1 mu xt(k),  xt = xh - x,                 (book eq. 3.63)
                      Phi = As^-1 (e^{As Ts} - I) = (1 - e^{-a Ts}) / a,  mu = e^{As Ts} = e^{-a Ts}
    low-pass filter   C(s) = omega / (s + omega):  u_ad(k) = e^{-omega Ts} u_ad(k-1)
                                                             + (1 - e^{-omega Ts}) sigma_h(k)
    control           the baseline with u_ad subtracted: A / m - u_ad[0:3] (the force, eq. 15
                      of Lee et al.) and W_dot* - u_ad[3:6] (the moment, eq. 16, through J)

The predictor is advanced over the period exactly for held inputs (x is sampled):
xh(k+1) = x(k) + mu xt(k) + Phi (f(k) + sigma_h(k)). With the law above that is
x(k) + Phi f(k): sigma_h is then the part of the measured change of x that f does not explain,
divided by Phi, and its noise is wide-band. C(s) decides what reaches the vehicle: the control's
adaptive part is sigma_h low-passed at omega (tests/test_l1_se3.py measures the roll-off).

One departure from L1Quad: L1Quad compensates only the matched part of the force uncertainty
(along the thrust axis) and leaves the two horizontal components as unmatched. Here the whole
world-frame force estimate is subtracted from A before b3d is formed: the geometric controller
tilts b3d freely, so the horizontal uncertainty is matched through the attitude loop (at the
attitude loop's bandwidth, above omega_pos). Nothing is frozen while saturated: sigma_h has no
memory to wind up (it is rebuilt every sample), and f uses the command as sent (thrust floor,
limits and yaw cut included).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from math import cos, exp, isfinite, sin

from numba import njit

from .kernel import (HELD_INPUT, I_ERATE, I_EUL, I_VEL, M_LAW, NOUT, O_BIAS, O_SLIDING, OK,
                     clamp_dt, command_tuple, commit, euler_to_body, hold, inputs_finite,
                     load_inputs, split)
from .layout import Layout
from .se3 import GAINS as SE3_GAINS
from .se3 import MEMORY as SE3_MEMORY
from .se3 import O_ACC, SE3, Se3Gains, se3_core, store_filter


@dataclass(frozen=True, slots=True)
class L1Se3Gains(Se3Gains):
    """Se3Gains plus the L1 augmentation: as_* the predictor's Hurwitz rate a (As = -a I)
    [1/s], omega_* the low-pass filter's bandwidth [rad/s], for the translational (pos) and
    rotational (att) channels."""

    as_pos_1_s: float = 10.0
    as_att_1_s: float = 10.0
    omega_pos_rad_s: float = 4.0
    omega_att_rad_s: float = 5.0

    def __post_init__(self):
        Se3Gains.__post_init__(self)
        for n in ("as_pos_1_s", "as_att_1_s", "omega_pos_rad_s", "omega_att_rad_s"):
            v = getattr(self, n)
            if not (isinstance(v, (int, float)) and isfinite(v) and v > 0.0):
                raise ValueError(f"{n} must be a positive finite number, not {v!r}")


# gains after se3's: a (pos, att), omega (pos, att)
GAINS = Layout("g l1-se3", (("a_s", 2), ("omega", 2)), start=SE3_GAINS.end)
L_AS, L_OM = GAINS["a_s"], GAINS["omega"]
# memory after se3's: predictor xh[6], sigma_h[6], u_ad[6], has a prediction
MEMORY = Layout("mem l1-se3", (("x_hat", 6), ("sigma_hat", 6), ("u_ad", 6), ("has", 1)),
                start=SE3_MEMORY.end)
P_XH, P_SIG, P_UAD, P_HAS = (MEMORY[f] for f in MEMORY.fields)
N_MEM = MEMORY.end - M_LAW


@njit(cache=True)
def l1_se3_law(inp, dt, g, mem, out):
    """One l1-se3 step over flat arrays (controllers.kernel): adaptation, filter, se3 with the
    filtered estimate subtracted, predictor advanced (module docstring)."""
    if not inputs_finite(inp):
        return hold(mem, out, HELD_INPUT)
    ts = clamp_dt(dt)
    phi, th = inp[I_EUL], inp[I_EUL + 1]
    wp, wq, wr_ = euler_to_body(sin(phi), cos(phi), sin(th), cos(th), inp[I_ERATE],
                                inp[I_ERATE + 1], inp[I_ERATE + 2])
    x = (inp[I_VEL], inp[I_VEL + 1], inp[I_VEL + 2], wp, wq, wr_)
    sig = out[O_SLIDING:O_SLIDING + 6]  # (out as scratch until the end: a hold rewrites it)
    uad = out[O_BIAS:O_BIAS + 6]
    mus = (exp(-g[L_AS] * ts), exp(-g[L_AS + 1] * ts))
    phis = ((1.0 - mus[0]) / g[L_AS], (1.0 - mus[1]) / g[L_AS + 1])
    eom = (exp(-g[L_OM] * ts), exp(-g[L_OM + 1] * ts))
    for i in range(6):
        c = 0 if i < 3 else 1
        xt = mem[P_XH + i] - x[i] if mem[P_HAS] != 0.0 else 0.0
        sig[i] = -(mus[c] / phis[c]) * xt  # sigma_h = -Phi^-1 mu xt
        uad[i] = eom[c] * mem[P_UAD + i] + (1.0 - eom[c]) * sig[i]
    s0, s1, s2, s3, s4, s5 = sig[0], sig[1], sig[2], sig[3], sig[4], sig[5]
    a0, a1, a2, a3, a4, a5 = uad[0], uad[1], uad[2], uad[3], uad[4], uad[5]
    (code, u1, u2, u3, u4, phid, dphid, thd, dthd, psid, p, q, r, wr,
     sat) = se3_core(inp, dt, g, mem, out, a0, a1, a2, a3, a4, a5)
    if code != OK:
        return hold(mem, out, code)
    store_filter(mem, out)
    sg = (s0, s1, s2, s3, s4, s5)
    ua = (a0, a1, a2, a3, a4, a5)
    for i in range(6):
        c = 0 if i < 3 else 1
        xt = mem[P_XH + i] - x[i] if mem[P_HAS] != 0.0 else 0.0
        # xh(k+1) = x(k) + mu xt(k) + Phi (f(k) + sigma_h(k))
        mem[P_XH + i] = x[i] + mus[c] * xt + phis[c] * (out[O_ACC + i] + sg[i])
        mem[P_SIG + i] = sg[i]
        mem[P_UAD + i] = ua[i]
    mem[P_HAS] = 1.0
    for i in range(O_SLIDING, NOUT):
        out[i] = math.nan  # no sliding surface or estimates of the paper's kind
    return commit(mem, out, u1, u2, u3, u4, phid, dphid, thd, dthd, psid, p, q, r, wr, sat, ts)


@njit(cache=True)
def l1_se3_call(pos, vel, euler, euler_rate, pos_d, vel_d, acc_d, yaw_d, yaw_rate_d, yaw_acc_d,
                dt, buf, n_g, n_mem):
    """l1_se3_law from Python (as controllers.bsc.bsc_call)."""
    g, mem, scr, out = split(buf, n_g, n_mem)
    load_inputs(scr, pos, vel, euler, euler_rate, pos_d, vel_d, acc_d, yaw_d, yaw_rate_d, yaw_acc_d)
    return command_tuple(l1_se3_law(scr, dt, g, mem, out), out)


class L1SE3(SE3):
    """se3 with L1 adaptive augmentation (module docstring)."""

    name = "l1-se3"
    _gains_cls = L1Se3Gains
    _law = staticmethod(l1_se3_law)  # the compiled law the offline engine flies
    _call = staticmethod(l1_se3_call)
    _law_mem = N_MEM

    def _law_gains(self, g: L1Se3Gains) -> list:
        return SE3._law_gains(self, g) + GAINS.pack(a_s=(g.as_pos_1_s, g.as_att_1_s),
                                                     omega=(g.omega_pos_rad_s, g.omega_att_rad_s))

    @property
    def sigma_hat(self) -> tuple:
        """The last piecewise-constant estimate sigma_h [m/s^2 world x3, rad/s^2 body x3]."""
        return tuple(self._mem[P_SIG:P_SIG + 6].tolist())

    @property
    def adaptive_term(self) -> tuple:
        """u_ad = C(s) sigma_h, what the last command subtracted (same units)."""
        return tuple(self._mem[P_UAD:P_UAD + 6].tolist())
