"""The compiled building blocks every control law shares, and the declared layouts of its arrays.

Each law (controllers/bsc.py, absmc.py, pid.py, se3.py, ...) is written once, as a numba function
over flat float64 arrays composed of the pieces below, and called from three places: its thin
Python class (`update(state, reference, dt) -> Command`, the companion's path), the compiled
offline flight loop (quadlink.offline.engine) and, through it, the sweep. The plain Python laws
of tests/test_controllers_reference.py, built from tests/law_oracles.py, pin every compiled law
bit for bit; docs/laws.md says how a law is put together and how to add one.

Arrays of a law, each block declared once (controllers.layout; offsets derived from it):
    inp (INP)  the state (pos, vel, euler, euler rates) then the reference (pos, vel, acc,
               yaw, yaw rate, yaw acceleration)
    g          gains: the model block (MODEL, from `model_block`), then from G_LAW the law's
               own block (e.g. controllers.absmc.GAINS)
    mem        memory: the common block (COMMON: command filter, omega_r, last output,
               counters), then from M_LAW the law's own estimates or integrators
    out (OUT)  the command, then the diagnostics (sliding, c1_hat, rho, bias): a law writes NaN
               into a block it has no value for
A law returns OK, or HELD_INPUT / HELD_COMMAND (non-finite input, or a command that overflowed:
out holds the last safe command, memory unchanged but M_HELD), or RAISE_INPUT / RAISE_COMMAND
when there is no earlier command to hold (the caller raises NonFiniteInput or ends the flight).

numba compiles each function on first use and caches the machine code (cache=True); see
docs/performance.md for what the first run costs.
"""
from __future__ import annotations

import math
import os
import sys
import threading
import time
from math import atan, cos, exp, sin, sqrt, tanh

from numba import njit

from . import jit
from .layout import Layout
from .params import ModelParams

jit.install()  # before any of the project's functions is decorated

# The position layer never asks for less than this fraction of g along world up (SPEC
# departure 8, "v3 + g is kept positive"): eq. 20 divides by v3 + g.
LIFT_MIN_FRACTION = 0.1
# PX4's rate-control glue clamps its loop dt to [0.125 ms, 20 ms]; so do we. A zero, negative
# or NaN dt becomes DT_MIN_S (the filter and the estimates then barely move), a long gap is cut
# to DT_MAX_S so one late tick cannot throw an estimate across its bounds.
DT_MIN_S = 1.25e-4
DT_MAX_S = 0.02

# return codes
OK, HELD_INPUT, HELD_COMMAND, RAISE_INPUT, RAISE_COMMAND = 0, 1, 2, 3, 4

# inp: the state, then the reference
INP = Layout("inp", (("pos", 3), ("vel", 3), ("euler", 3), ("euler_rate", 3), ("pos_d", 3),
                     ("vel_d", 3), ("acc_d", 3), ("yaw_d", 1), ("yaw_rate_d", 1),
                     ("yaw_acc_d", 1)))
I_STATE, I_REF = INP["pos"], INP["pos_d"]
I_POS, I_VEL, I_EUL, I_ERATE = INP["pos"], INP["vel"], INP["euler"], INP["euler_rate"]
I_POSD, I_VELD, I_ACCD = INP["pos_d"], INP["vel_d"], INP["acc_d"]
I_YAWD, I_YAWRD, I_YAWAD = INP["yaw_d"], INP["yaw_rate_d"], INP["yaw_acc_d"]
N_INP = INP.size

# out: the command, then the diagnostics (a law without an estimate writes NaN into its block)
OUT = Layout("out", (("u1", 1), ("u2", 1), ("u3", 1), ("u4", 1), ("phi_d", 1), ("theta_d", 1),
                     ("psi_d", 1), ("p", 1), ("q", 1), ("r", 1), ("sat", 1), ("sliding", 6),
                     ("c1", 6), ("rho", 6), ("bias", 6)))
O_U1, O_U2, O_U3, O_U4 = OUT["u1"], OUT["u2"], OUT["u3"], OUT["u4"]
O_PHID, O_THD, O_PSID = OUT["phi_d"], OUT["theta_d"], OUT["psi_d"]
O_P, O_Q, O_R, O_SAT = OUT["p"], OUT["q"], OUT["r"], OUT["sat"]
O_SLIDING, O_C1, O_RHO, O_BIAS = OUT["sliding"], OUT["c1"], OUT["rho"], OUT["bias"]
NOUT = OUT.size

# the model block of g (model_block fills it), then the law's own gains from G_LAW
MODEL = Layout("g model", (
    ("m", 1), ("g", 1), ("thrust_max", 1), ("tan_tilt", 1), ("ix", 1), ("iy", 1), ("iz", 1),
    ("cg1", 1), ("cg2", 1), ("cg3", 1), ("jr1", 1), ("jr2", 1), ("w_min", 1), ("a2_max", 1),
    ("inv_kp", 1), ("inv_kpl", 1), ("inv_cd", 1), ("w2_top", 1), ("w2_top4", 1),
    ("wn", 1), ("neg_wn", 1), ("kf_over_m", 3), ("ka_over_i", 3)))
(G_M, G_G, G_TMAX, G_TTILT, G_IX, G_IY, G_IZ, G_CG1, G_CG2, G_CG3, G_JR1, G_JR2, G_WMIN,
 G_A2MAX, G_IKP, G_IKL, G_ICD, G_TOP, G_TOP4, G_WN, G_NWN, G_KFM, G_KAI) = (
    MODEL[f] for f in MODEL.fields)
G_LAW = MODEL.end

# the common block of mem (commit and hold keep it), then the law's own memory from M_LAW
COMMON = Layout("mem common", (("has_fs", 1), ("fs", 4), ("wr", 1), ("updates", 1), ("dt", 1),
                               ("held", 1), ("sat", 1), ("has_last", 1), ("last", NOUT)))
(M_HAS_FS, M_FS, M_WR, M_UPDATES, M_DT, M_HELD, M_SAT, M_HAS_LAST, M_LAST) = (
    COMMON[f] for f in COMMON.fields)
M_LAW = COMMON.end


def _compiled(dispatcher) -> int:
    """How many signatures numba had to compile (not load) in this process; a plain-int first
    argument is numba asking for a constant (literally), not a compilation."""
    from numba import types
    return sum(n for sig, n in dispatcher.stats.cache_misses.items()
               if not (isinstance(sig[0], types.Integer) and not isinstance(sig[0], types.Literal)))


def _has_cache(dispatcher) -> bool:
    try:  # numba's index file for this function: absent before its first compilation
        return os.path.exists(dispatcher._cache._cache_file._index_path)
    except AttributeError:
        return True  # (an unknown numba: say it afterwards only)


def announce_compile(what: str, dispatcher, fn, *args):
    """fn(*args), where fn compiles or loads `dispatcher`'s machine code, saying on stderr in
    one line when numba compiles (first run on a machine, or after an upgrade): announced
    as it starts when nothing is cached yet, and finished with the time it took. A cached
    load says nothing."""
    t0 = time.perf_counter()
    before = _compiled(dispatcher)
    said = threading.Event()

    def start():
        said.set()
        print(f"{what}: compiling (first run only, cached for the next runs) ...", end="",
              file=sys.stderr, flush=True)

    timer = threading.Timer(1.0, start)
    timer.daemon = True
    if not _has_cache(dispatcher):
        timer.start()
    try:
        with jit.without_scipy_blas():
            return fn(*args)
    finally:
        timer.cancel()
        took = time.perf_counter() - t0
        if said.is_set():
            print(f" done in {took:.1f} s", file=sys.stderr, flush=True)
        elif _compiled(dispatcher) > before and took > 1.0:
            print(f"{what}: compiled in {took:.1f} s (first run only, cached for the next runs)",
                  file=sys.stderr, flush=True)


def model_block(model: ModelParams) -> list:
    """The model constants a law uses, computed as the Python laws always did (same floats)."""
    m = model
    thrust_max = m.thrust_max_n
    a_max = thrust_max / m.mass_kg
    # no rotor range (the autopilot allocates): rotor_shape reads an infinite top as "no limits"
    w2_max = m.rotor_speed_max_rad_s ** 2 if m.rotor_limits else math.inf
    ix, iy, iz = m.ixx_kg_m2, m.iyy_kg_m2, m.izz_kg_m2
    return MODEL.pack(
        m=m.mass_kg, g=m.g_m_s2, thrust_max=thrust_max, tan_tilt=math.tan(m.tilt_max_rad),
        ix=ix, iy=iy, iz=iz, cg1=(iy - iz) / ix, cg2=(iz - ix) / iy, cg3=(ix - iy) / iz,
        jr1=m.jr_kg_m2 / ix, jr2=m.jr_kg_m2 / iy, w_min=LIFT_MIN_FRACTION * m.g_m_s2,
        a2_max=a_max * a_max, inv_kp=1.0 / m.kp_n_s2, inv_kpl=1.0 / (m.kp_n_s2 * m.arm_m),
        inv_cd=1.0 / m.cd_nm_s2, w2_top=w2_max, w2_top4=4.0 * w2_max, wn=0.0, neg_wn=0.0,
        kf_over_m=m.drag_over_mass(), ka_over_i=m.drag_over_inertia())


@njit(cache=True)
def split(buf, n_g, n_mem):
    """(g, mem, scr, out): the views of a Python-side controller's one array."""
    a = n_g + n_mem
    return buf[:n_g], buf[n_g:a], buf[a:a + N_INP], buf[a + N_INP:a + N_INP + NOUT]


@njit(cache=True)
def load_inputs(inp, pos, vel, euler, euler_rate, pos_d, vel_d, acc_d, yaw_d, yaw_rate_d, yaw_acc_d):
    """inp (INP) from a State's and a Reference's fields."""
    for i in range(3):
        inp[I_POS + i] = pos[i]
        inp[I_VEL + i] = vel[i]
        inp[I_EUL + i] = euler[i]
        inp[I_ERATE + i] = euler_rate[i]
        inp[I_POSD + i] = pos_d[i]
        inp[I_VELD + i] = vel_d[i]
        inp[I_ACCD + i] = acc_d[i]
    inp[I_YAWD] = yaw_d
    inp[I_YAWRD] = yaw_rate_d
    inp[I_YAWAD] = yaw_acc_d


@njit(cache=True)
def state_of(inp):
    """(x, y, z, vx, vy, vz, phi, theta, psi, phi_dot, theta_dot, psi_dot) from inp."""
    return (inp[I_POS], inp[I_POS + 1], inp[I_POS + 2], inp[I_VEL], inp[I_VEL + 1],
            inp[I_VEL + 2], inp[I_EUL], inp[I_EUL + 1], inp[I_EUL + 2], inp[I_ERATE],
            inp[I_ERATE + 1], inp[I_ERATE + 2])


@njit(cache=True)
def reference_of(inp):
    """(x_d, y_d, z_d, vx_d, vy_d, vz_d, ax_d, ay_d, az_d, psi_d, psi_d_dot, psi_d_ddot)."""
    return (inp[I_POSD], inp[I_POSD + 1], inp[I_POSD + 2], inp[I_VELD], inp[I_VELD + 1],
            inp[I_VELD + 2], inp[I_ACCD], inp[I_ACCD + 1], inp[I_ACCD + 2], inp[I_YAWD],
            inp[I_YAWRD], inp[I_YAWAD])


@njit(cache=True)
def command_tuple(code, out):
    """What every law's Python entry returns: (code, u1, moments, angles, rates, saturated,
    sliding, c1_hat, rho, bias), read from out by the OUT layout (ControllerBase unpacks it)."""
    s, c, r, b = O_SLIDING, O_C1, O_RHO, O_BIAS
    return (code, out[O_U1], (out[O_U2], out[O_U3], out[O_U4]),
            (out[O_PHID], out[O_THD], out[O_PSID]), (out[O_P], out[O_Q], out[O_R]),
            out[O_SAT] != 0.0,
            (out[s], out[s + 1], out[s + 2], out[s + 3], out[s + 4], out[s + 5]),
            (out[c], out[c + 1], out[c + 2], out[c + 3], out[c + 4], out[c + 5]),
            (out[r], out[r + 1], out[r + 2], out[r + 3], out[r + 4], out[r + 5]),
            (out[b], out[b + 1], out[b + 2], out[b + 3], out[b + 4], out[b + 5]))


@njit(cache=True)
def position_errors(inp):
    """(e_x, e_y, e_z, e_dot_x, e_dot_y, e_dot_z): e = q - q_d per position axis."""
    return (inp[I_POS] - inp[I_POSD], inp[I_POS + 1] - inp[I_POSD + 1],
            inp[I_POS + 2] - inp[I_POSD + 2], inp[I_VEL] - inp[I_VELD],
            inp[I_VEL + 1] - inp[I_VELD + 1], inp[I_VEL + 2] - inp[I_VELD + 2])


@njit(cache=True)
def attitude_errors(inp, phid, dphid, thd, dthd):
    """(e_phi, e_theta, e_psi, and their rates): e = eta - eta_d, the yaw error wrapped to
    [-pi, pi); psi_d and its rate are the reference's."""
    return (inp[I_EUL] - phid, inp[I_EUL + 1] - thd, wrap_pi(inp[I_EUL + 2] - inp[I_YAWD]),
            inp[I_ERATE] - dphid, inp[I_ERATE + 1] - dthd, inp[I_ERATE + 2] - inp[I_YAWRD])


@njit(cache=True)
def backstep(e, de, dd, c0, k):
    """Lemma 1's virtual control for one axis (eqs. 12, 19, 26): nu = -e - c0 e_dot + q_dd_d - k,
    with k the law's feedback on the surface S = c0 e + e_dot (BSC: a1 S; ABSMC: c1_hat sw(S))."""
    return -e - c0 * de + dd - k


@njit(cache=True)
def switch(s, ieps, sign):
    """sw(S): tanh(S / eps) (Remark 4, departure 6; ieps = 1 / eps) or sign(S)."""
    if sign:
        return 1.0 if s > 0.0 else -1.0 if s < 0.0 else 0.0
    return tanh(s * ieps)


@njit(cache=True)
def sliding_axis(e, de, dd, c0, c1, ieps, sign):
    """One sliding-mode axis, eqs. 26, 28, 31: (S, nu) with S = c0 e + e_dot and
    nu = -e - c0 e_dot + q_dd_d - c1_hat sw(S)."""
    s = c0 * e + de
    return s, backstep(e, de, dd, c0, c1 * switch(s, ieps, sign))


@njit(cache=True)
def attitude_moments(g, nu_f, nu_t, nu_s, dphi, dth, dpsi, wr, drag_f, drag_t, drag_s,
                     b_f, b_t, b_s):
    """The attitude layer of every backstepping law (eqs. 23, 31, 38; departure 5):
    u_j = I_j (nu_j - f_j^0 + drag_j - b_j), f^0 the gyroscopic coupling and the rotor
    gyroscopic term (omega_r = wr, from the previous command); drag_j the law's angular-drag
    compensation (k/I q_dot|q_dot| known, or rho_j times it estimated), b_j a bias estimate
    (0 for laws without one: subtracting 0.0 changes no bit)."""
    u2 = g[G_IX] * (nu_f - g[G_CG1] * dth * dpsi + g[G_JR1] * dth * wr + drag_f - b_f)
    u3 = g[G_IY] * (nu_t - g[G_CG2] * dphi * dpsi - g[G_JR2] * dphi * wr + drag_t - b_t)
    u4 = g[G_IZ] * (nu_s - g[G_CG3] * dphi * dth + drag_s - b_s)
    return u2, u3, u4


@njit(cache=True)
def euler_to_body(sf, cf, st, ct, a, b, c):
    """W(eta): FLU body rates (p, q, r) from ZYX Euler-angle rates (a, b, c) at roll phi and
    pitch theta (sf = sin phi, cf = cos phi, st = sin theta, ct = cos theta)."""
    return a - st * c, cf * b + sf * ct * c, cf * ct * c - sf * b


@njit(cache=True)
def rate_setpoint(inp, ef, et, es, dphid, dthd, c0f, c0t, c0s):
    """The backstepping virtual rate eta_dot_d - c0 e (the rate that puts the attitude on
    S = 0), through W(eta) at the current attitude: (p, q, r)."""
    phi, th = inp[I_EUL], inp[I_EUL + 1]
    return euler_to_body(sin(phi), cos(phi), sin(th), cos(th), dphid - c0f * ef,
                         dthd - c0t * et, inp[I_YAWRD] - c0s * es)


@njit(cache=True)
def clamp_dt(dt):
    if not dt >= DT_MIN_S:  # also NaN
        return DT_MIN_S
    if dt > DT_MAX_S:
        return DT_MAX_S
    return dt


@njit(cache=True)
def wrap_pi(a):
    if -math.pi <= a < math.pi:
        return a
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@njit(cache=True)
def inputs_finite(inp):
    """The sum of the 24 inputs, in the Python laws' order (an overflowing sum counts too)."""
    s = inp[0]
    for i in range(1, N_INP):
        s = s + inp[i]
    return math.isfinite(s)


@njit(cache=True)
def thrust_and_angles(v1, v2, v3, psid, g):
    """Paper eqs. 10 and 20 with SPEC departure 8's limits (its oracle
    tests/law_oracles.thrust_and_angles documents them). Returns (u1 [N], phi_d, theta_d [rad], saturated)."""
    m = g[G_M]
    w = v3 + g[G_G]
    h2 = v1 * v1 + v2 * v2
    h_max = w * g[G_TTILT]
    a2 = h2 + w * w
    if not (w < g[G_WMIN] or h2 > h_max * h_max or a2 > g[G_A2MAX]):  # no limit acts
        cp = cos(psid)
        sp = sin(psid)
        th_r = atan((v1 * cp + v2 * sp) / w)
        phi_r = atan(cos(th_r) * (v1 * sp - v2 * cp) / w)
        return m * sqrt(a2), phi_r, th_r, False
    sat = False
    w = v3 + g[G_G]
    w_min = LIFT_MIN_FRACTION * g[G_G]
    if w < w_min:
        w = w_min
        sat = True
    h2 = v1 * v1 + v2 * v2
    h_max = w * g[G_TTILT]
    if h2 > h_max * h_max:
        k = h_max / sqrt(h2)
        v1 *= k
        v2 *= k
        h2 = h_max * h_max
        sat = True
    a_max = g[G_TMAX] / m
    a2 = h2 + w * w
    if a2 > a_max * a_max:
        sat = True
        if w >= a_max:
            w = a_max
            v1 = 0.0
            v2 = 0.0
        else:
            k = sqrt(a_max * a_max - w * w) / sqrt(h2)
            v1 *= k
            v2 *= k
        a2 = a_max * a_max
    cp, sp = cos(psid), sin(psid)
    theta_d = atan((v1 * cp + v2 * sp) / w)
    phi_d = atan(cos(theta_d) * (v1 * sp - v2 * cp) / w)
    return m * sqrt(a2), phi_d, theta_d, sat


@njit(cache=True)
def command_filter(mem, phi_r, th_r, dt, g):
    """The critically damped filter on (phi_d, theta_d) (oracle: tests/law_oracles.CommandFilter):
    returns (phi, phi_dot, phi_ddot, theta, theta_dot, theta_ddot); `commit` stores it."""
    if mem[M_HAS_FS] == 0.0:  # first sample: at rest on its input
        return phi_r, 0.0, 0.0, th_r, 0.0, 0.0
    wn = g[G_WN]
    nwn = g[G_NWN]
    ewt = exp(-wn * dt)
    wdt = wn * dt
    xp, vp, xt, vt = mem[M_FS], mem[M_FS + 1], mem[M_FS + 2], mem[M_FS + 3]
    e0 = xp - phi_r
    b = vp + wn * e0
    e1 = (e0 + b * dt) * ewt
    dphid = (vp - wdt * b) * ewt
    e0 = xt - th_r
    b = vt + wn * e0
    e2 = (e0 + b * dt) * ewt
    dthd = (vt - wdt * b) * ewt
    return (phi_r + e1, dphid, nwn * (wn * e1 + 2.0 * dphid),
            th_r + e2, dthd, nwn * (wn * e2 + 2.0 * dthd))


@njit(cache=True)
def rotor_shape(u1, u2, u3, u4, g, sat):
    """Yaw gives way first, then omega_r from the clipped rotor speeds (oracle: tests/law_oracles.RotorModel.shape).
    Returns (u4, omega_r, saturated). An infinite top (ModelParams.rotor_limits False) cuts
    nothing and flags nothing; omega_r still uses speeds clipped at zero."""
    icd = g[G_ICD]
    top = g[G_TOP]
    top4 = g[G_TOP4]
    a = u1 * g[G_IKP]
    b = u2 * g[G_IKL]
    c = u3 * g[G_IKL]
    d = u4 * icd
    ab2 = 2.0 * (b if b > 0.0 else -b)
    ac2 = 2.0 * (c if c > 0.0 else -c)
    lo = a + ac2 - top4
    lo2 = ab2 - a
    if lo2 > lo:
        lo = lo2
    hi = a - ac2
    hi2 = top4 - a - ab2
    if hi2 < hi:
        hi = hi2
    limited = top < math.inf
    if limited and not lo <= d <= hi:
        sat = True
        d = (lo if d < lo else hi) if lo <= hi else 0.5 * (lo + hi)
        u4 = d / icd
    s24 = 0.5 * (a + d)
    s13 = 0.5 * (a - d)
    w1 = 0.5 * (s13 - c)
    w2 = 0.5 * (s24 - b)
    w3 = 0.5 * (s13 + c)
    w4 = 0.5 * (s24 + b)
    if (w1 < 0.0 or w1 > top or w2 < 0.0 or w2 > top
            or w3 < 0.0 or w3 > top or w4 < 0.0 or w4 > top):
        if limited:
            sat = True  # a rotor out of range: clipped as the vehicle's mixer does
        w1 = 0.0 if w1 < 0.0 else top if w1 > top else w1
        w2 = 0.0 if w2 < 0.0 else top if w2 > top else w2
        w3 = 0.0 if w3 < 0.0 else top if w3 > top else w3
        w4 = 0.0 if w4 < 0.0 else top if w4 > top else w4
    return u4, sqrt(w1) - sqrt(w2) + sqrt(w3) - sqrt(w4), sat


@njit(cache=True)
def hold(mem, out, code):
    """Non-finite input or command: the last safe command again (memory unchanged), or the
    RAISE_* code when there is none."""
    if mem[M_HAS_LAST] == 0.0:
        return code + 2
    for i in range(NOUT):
        out[i] = mem[M_LAST + i]
    mem[M_HELD] = 1.0
    return code


@njit(cache=True)
def commit(mem, out, u1, u2, u3, u4, phid, dphid, thd, dthd, psid, p, q, r, wr, sat, dt):
    """A finite command: written to out (and kept as the last safe one), filter and omega_r
    stored, counters advanced. The law fills its diagnostics in out first."""
    out[O_U1] = u1
    out[O_U2] = u2
    out[O_U3] = u3
    out[O_U4] = u4
    out[O_PHID] = phid
    out[O_THD] = thd
    out[O_PSID] = psid
    out[O_P] = p
    out[O_Q] = q
    out[O_R] = r
    out[O_SAT] = 1.0 if sat else 0.0
    for i in range(NOUT):
        mem[M_LAST + i] = out[i]
    mem[M_HAS_LAST] = 1.0
    mem[M_HAS_FS] = 1.0
    mem[M_FS] = phid
    mem[M_FS + 1] = dphid
    mem[M_FS + 2] = thd
    mem[M_FS + 3] = dthd
    mem[M_WR] = wr
    mem[M_SAT] = 1.0 if sat else 0.0
    mem[M_HELD] = 0.0
    mem[M_DT] = dt
    mem[M_UPDATES] += 1.0
    return OK
