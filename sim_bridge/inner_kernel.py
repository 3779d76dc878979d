"""The bundled vehicle's inner-loop arithmetic that runs every control tick, compiled (numba,
cache=True): the measured-derivative filters and PX4's rate PID. sim_bridge/inner.py keeps the
loops' structure (demand kinds, attitude and position loops) and calls these;
tests/test_vehicle_inner.py checks them against the plain formulas.

Filter state `st`: body rates [3], previous body rates [3], have previous rates, angular
acceleration [3], previous velocity [3], have previous velocity, velocity derivative [3].
"""
from __future__ import annotations

import math

from numba import njit

ST_RATE, ST_PREV_RATE, ST_HAS_RATE, ST_ANG_ACC = 0, 3, 6, 7
ST_PREV_VEL, ST_HAS_VEL, ST_VEL_DOT = 10, 13, 14
N_ST = 17
RATE_ERR_SCALE = math.radians(400.0)  # the rate integrator's gain shrinks for larger errors


@njit(cache=True)
def filter_derivatives(x, dt, cutoff_hz, st):
    """Body rates omega = W(eta) eta_dot from the 12-state x, then the low-passed angular
    acceleration (D-term cutoff, 0: off) and velocity derivative (5 Hz, as PX4's) into st.
    Returns the body rates."""
    sphi, cphi = math.sin(x[6]), math.cos(x[6])
    sth, cth = math.sin(x[7]), math.cos(x[7])
    rate = (x[9] - sth * x[11], cphi * x[10] + sphi * cth * x[11], -sphi * x[10] + cphi * cth * x[11])
    a = 1.0 if cutoff_hz <= 0.0 else dt / (dt + 1.0 / (2.0 * math.pi * cutoff_hz))
    av = dt / (dt + 1.0 / (2.0 * math.pi * 5.0))
    for k in range(3):
        if st[ST_HAS_RATE] != 0.0:
            f = st[ST_ANG_ACC + k]
            st[ST_ANG_ACC + k] = f + a * ((rate[k] - st[ST_PREV_RATE + k]) / dt - f)
        st[ST_PREV_RATE + k] = rate[k]
        st[ST_RATE + k] = rate[k]
        if st[ST_HAS_VEL] != 0.0:
            f = st[ST_VEL_DOT + k]
            st[ST_VEL_DOT + k] = f + av * ((x[3 + k] - st[ST_PREV_VEL + k]) / dt - f)
        st[ST_PREV_VEL + k] = x[3 + k]
    st[ST_HAS_RATE] = 1.0
    st[ST_HAS_VEL] = 1.0
    return rate


@njit(cache=True)
def rate_control(rate, rate_sp, ang_acc, dt, frozen, g, integral):
    """PX4 RateControl: torque = P e + I + FF rate_sp - D angular_accel (normalized). g: P[3],
    I[3], D[3], FF[3], integrator limits[3]. The integrator is frozen (landed or saturated),
    its gain shrinks for large errors, and a non-finite step leaves it as it was."""
    out0 = out1 = out2 = 0.0
    for k in range(3):
        e = rate_sp[k] - rate[k]
        o = g[k] * e + integral[k] - g[6 + k] * ang_acc[k] + g[9 + k] * rate_sp[k]
        if k == 0:
            out0 = o
        elif k == 1:
            out1 = o
        else:
            out2 = o
        if not frozen:
            f = e / RATE_ERR_SCALE
            f = max(0.0, 1.0 - f * f)
            v = integral[k] + f * g[3 + k] * e * dt
            if math.isfinite(v):
                lim = g[12 + k]
                integral[k] = -lim if v < -lim else lim if v > lim else v
    return out0, out1, out2


def warm() -> None:
    """Load (or compile) both now, not at the first control tick of a flight."""
    import numpy as np
    filter_derivatives((0.0,) * 12, 4e-3, 30.0, np.zeros(N_ST))
    rate_control((0.0,) * 3, (0.0,) * 3, (0.0,) * 3, 4e-3, False, np.zeros(15), np.zeros(3))
