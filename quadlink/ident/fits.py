"""The fits of `quadlink identify`: pure numpy, no I/O, one function per quantity.

Every fit takes sampled arrays (seconds, SI units) and returns a frozen record that carries its
own quality (`Quality`: R^2, the normalised residual and the number of samples). A fit whose
data cannot support it raises `FitRefused` naming the quantity and the reason; nothing
downstream ever sees an untrustworthy number.

The response model of a setpoint u (held from each sample's instant, as the autopilot holds
it) to a measured output y is

    y(t) = K * L(u)(t - d) + b

with dead time d and L a first-order lag (time constant tau) or, when that leaves a
structured residual, two first-order lags in a row. The fit runs on a 1 ms grid: the lag is
filtered exactly for every candidate time constant at once, and each whole-millisecond delay
is then one shifted read of those filtered signals, so the search is exhaustive (no local
minima) and the linear K and b are solved in closed form for every (d, tau).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

GRID_S = 0.001  # the fine grid: delays are found to the millisecond
TAUS_S = np.geomspace(0.002, 0.5, 48)  # first pass; the best is refined to ~1 %
# A first-order fit leaving more than this normalised residual is tried as second order.
SECOND_ORDER_NRMSE = 0.02
# The thresholds below which a fit is refused (why: a vehicle that answers with less than a
# third of the command, or whose answer the model cannot explain, tells nothing to trust).
MIN_R2 = 0.9
MIN_GAIN = 0.3


class FitRefused(ValueError):
    """A fit that is not trustworthy: the message names the quantity and the reason."""


@dataclass(frozen=True)
class Quality:
    r2: float       # 1 - residual variance / output variance
    nrmse: float    # residual RMS / output standard deviation
    samples: int    # samples the fit used


@dataclass(frozen=True)
class LagFit:
    delay_s: float
    tau_s: float        # first-order lag, or the slower of two
    tau2_s: float       # the faster of two lags (0: first order)
    gain: float         # K: output per unit of input, steady state
    offset: float       # b: output with zero input
    quality: Quality

    @property
    def order(self) -> int:
        return 1 if self.tau2_s == 0.0 else 2

    @property
    def lag_s(self) -> float:
        """The lags as one first-order time constant (their sum: the same mean delay)."""
        return self.tau_s + self.tau2_s


def _quality(y: np.ndarray, resid: np.ndarray) -> Quality:
    sst = float(np.sum((y - y.mean()) ** 2))
    sse = float(np.sum(resid ** 2))
    n = len(y)
    r2 = 1.0 - sse / sst if sst > 0 else 0.0
    nrmse = math.sqrt(sse / n) / math.sqrt(sst / n) if sst > 0 else math.inf
    return Quality(r2, nrmse, n)


def held_on_grid(t_s: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(grid times, u held from each sample's instant until the next) on the 1 ms grid."""
    n = int(np.rint((t_s[-1] - t_s[0]) / GRID_S)) + 1
    g = t_s[0] + GRID_S * np.arange(n)
    idx = np.searchsorted(t_s, g + 1e-9, side="right") - 1
    return g, u[np.clip(idx, 0, len(u) - 1)]


def lag_filter(u: np.ndarray, taus_s: np.ndarray) -> np.ndarray:
    """u (on the grid) through a first-order lag of each time constant: (len(taus), len(u)),
    exact for an input held over each grid step, starting at rest on u[0]."""
    u = np.asarray(u, dtype=float)
    return _lag_rows(np.broadcast_to(u, (len(taus_s), len(u))), np.asarray(taus_s, dtype=float))


def _lag_rows(U: np.ndarray, taus_s) -> np.ndarray:
    """Each row of U through a first-order lag (one time constant per row, or one for all)."""
    a = np.broadcast_to(np.exp(-GRID_S / np.asarray(taus_s, dtype=float)), (U.shape[0],))
    b = 1.0 - a
    out = np.empty(U.shape)
    x = U[:, 0].copy()
    for k in range(U.shape[1]):
        out[:, k] = x
        x = a * x + b * U[:, k]
    return out


def _scan(X: np.ndarray, pos: np.ndarray, y: np.ndarray, max_delay_steps: int, lo: int = 0):
    """Best (sse, delay steps, row, K, b) over rows of X and whole-step delays lo..max: every
    5th step first, then every step around the best (the residual is smooth in the delay)."""
    coarse = _scan_at(X, pos, y, range(lo, max_delay_steps + 1, 5))
    d0 = coarse[1]
    return _scan_at(X, pos, y, range(max(lo, d0 - 5), min(max_delay_steps, d0 + 5) + 1))


def _scan_at(X, pos, y, delays):
    best = (math.inf, 0, 0, 0.0, 0.0)
    ym = y.mean()
    yc = y - ym
    syy = float(yc @ yc)
    for d in delays:
        x = X[:, pos - d]
        xm = x.mean(axis=1, keepdims=True)
        xc = x - xm
        sxx = np.einsum("ij,ij->i", xc, xc)
        sxy = xc @ yc
        with np.errstate(divide="ignore", invalid="ignore"):
            k = np.where(sxx > 0, sxy / sxx, 0.0)
        sse = syy - k * sxy
        i = int(np.argmin(sse))
        if sse[i] < best[0]:
            best = (float(sse[i]), d, i, float(k[i]), float(ym - k[i] * xm[i, 0]))
    return best


def slewed(u: np.ndarray, rate_per_s: float) -> np.ndarray:
    """u (on the grid) slewed at most `rate_per_s` per second: an autopilot's own input
    shaping of a rate setpoint (ArduCopter's ATC_ACCEL_*_MAX), which makes the answer to a
    large step a ramp that no delayed lag explains (ArduCopter SITL's yaw: R^2 0.83)."""
    step = rate_per_s * GRID_S
    out = np.empty(len(u))
    x = float(u[0])
    for k, v in enumerate(u.tolist()):
        x += min(max(v - x, -step), step)
        out[k] = x
    return out


def fit_lag(t_s, u, y, what: str, *, max_delay_s: float = 0.2, eval_mask=None,
            min_gain: float = MIN_GAIN, min_r2: float = MIN_R2, accel_max: float = 0.0) -> LagFit:
    """Delay and lag from input u (held from each t_s) to output y measured at t_s.
    `eval_mask`: the samples the residual is taken over (the excitation's); `what` names the
    quantity in a refusal; `accel_max` > 0: the autopilot slews the input at most this fast
    [unit/s] before its loop (`slewed`), and the delay and lag are the loop's after it."""
    t_s, u, y = (np.asarray(a, dtype=float) for a in (t_s, u, y))
    ok = np.isfinite(t_s) & np.isfinite(u) & np.isfinite(y)
    if eval_mask is None:
        eval_mask = np.ones(len(t_s), dtype=bool)
    if np.count_nonzero(ok) < 50:
        raise FitRefused(f"{what}: {np.count_nonzero(ok)} usable samples (50 needed)")
    t_s, u, y, eval_mask = t_s[ok], u[ok], y[ok], np.asarray(eval_mask)[ok]
    if np.any(eval_mask):  # only what the residual needs: the window and a second before it
        te = t_s[eval_mask]
        near = (t_s >= te.min() - 1.0) & (t_s <= te.max())
        t_s, u, y, eval_mask = t_s[near], u[near], y[near], eval_mask[near]
    if np.any(np.diff(t_s) <= 0):
        order = np.argsort(t_s, kind="stable")
        t_s, u, y, eval_mask = t_s[order], u[order], y[order], eval_mask[order]
        keep = np.concatenate(([True], np.diff(t_s) > 0))
        t_s, u, y, eval_mask = t_s[keep], u[keep], y[keep], eval_mask[keep]
    if float(np.std(u[eval_mask])) < 1e-6:
        raise FitRefused(f"{what}: the command was not excited (no variation to fit)")
    g, ug = held_on_grid(t_s, u)
    if accel_max > 0:
        ug = slewed(ug, accel_max)
    pos = np.rint((t_s - g[0]) / GRID_S).astype(int)
    dmax = int(round(max_delay_s / GRID_S))
    use = eval_mask & (pos - dmax >= 0)
    if np.count_nonzero(use) < 50:
        raise FitRefused(f"{what}: too short to fit a delay of up to {max_delay_s:g} s")
    p, yy = pos[use], y[use]
    X1 = lag_filter(ug, TAUS_S)
    sse, d, i, k, b = _scan(X1, p, yy, dmax)
    # refine the time constant around the first pass's best
    fine = TAUS_S[i] * np.geomspace(0.88, 1.14, 27)
    sse, d, i, k, b = _scan(lag_filter(ug, fine), p, yy, dmax)
    fit = LagFit(d * GRID_S, float(fine[i]), 0.0, k, b, Quality(0, 0, 0))
    q = _quality(yy, yy - (k * lag_filter(ug, fine[i:i + 1])[0, p - d] + b))
    fit = LagFit(fit.delay_s, fit.tau_s, 0.0, k, b, q)
    if q.nrmse > SECOND_ORDER_NRMSE:
        fit2 = _second_order(ug, p, yy, dmax, fit)
        if fit2 is not None and fit2.quality.nrmse < 0.7 * q.nrmse:
            fit = fit2
    _check(fit, what, min_gain, min_r2)
    return fit


def _second_order(ug, p, yy, dmax, first: LagFit) -> LagFit | None:
    taus = np.geomspace(0.002, max(0.01, 1.5 * first.tau_s), 20)
    best = None
    X1 = lag_filter(ug, taus)
    for j, tau_fast in enumerate(taus):
        X2 = _lag_rows(X1[j:], tau_fast)
        # two lags in a row look like one with more dead time: the delay is at most the first's
        sse, d, i, k, b = _scan(X2, p, yy, min(dmax, int(round(first.delay_s / GRID_S)) + 3))
        if best is None or sse < best[0]:
            best = (sse, d, taus[j + i], tau_fast, k, b, X2[i])
    if best is None:
        return None
    sse, d, slow, fast, k, b, x = best
    q = _quality(yy, yy - (k * x[p - d] + b))
    return LagFit(d * GRID_S, float(slow), float(fast), k, b, q)


def _check(fit: LagFit, what: str, min_gain: float, min_r2: float) -> None:
    q = fit.quality
    if not (fit.gain >= min_gain):
        raise FitRefused(f"{what}: the vehicle answers with {fit.gain:.3g} x the command (at least "
                         f"{min_gain:g} needed): it does not respond on this axis (a stuck or "
                         f"disabled loop, or a setpoint the autopilot ignores)")
    if not (q.r2 >= min_r2):
        raise FitRefused(f"{what}: the delay-and-lag model explains R^2 = {q.r2:.3f} of the answer "
                         f"(at least {min_r2:g} needed): the response is not a delayed lag")


# ----------------------------------------------------------------------------- derived signals

def distinct(t_s) -> np.ndarray:
    """Indices of each stamp's first sample, in time order. A loop faster than the
    autopilot's telemetry (any real-time flight) logs one message's sample in several rows
    with the same stamp: a time base for differences must take each stamp once."""
    _, first = np.unique(np.asarray(t_s, dtype=float), return_index=True)
    return first


def derivative(t_s: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Central differences on the samples' own clock (one-sided at the ends), over the
    distinct stamps and read back at every sample (a repeated stamp has its first's value)."""
    t_s, x = np.asarray(t_s, dtype=float), np.asarray(x, dtype=float)
    i = distinct(t_s)
    if len(i) < 2:
        return np.full(len(x), np.nan)
    return np.interp(t_s, t_s[i], np.gradient(x[i], t_s[i]))


def body_rates(euler: np.ndarray, euler_rate: np.ndarray) -> np.ndarray:
    """(N, 3) body rates from Euler angles and their rates (either convention pair)."""
    phi, th = euler[:, 0], euler[:, 1]
    dphi, dth, dpsi = euler_rate[:, 0], euler_rate[:, 1], euler_rate[:, 2]
    sp, cp, st, ct = np.sin(phi), np.cos(phi), np.sin(th), np.cos(th)
    return np.column_stack((dphi - st * dpsi, cp * dth + sp * ct * dpsi, -sp * dth + cp * ct * dpsi))


def thrust_axis(euler: np.ndarray) -> np.ndarray:
    """(N, 3) the body z axis in the world (NWU/FLU, ZYX Euler angles)."""
    phi, th, psi = euler[:, 0], euler[:, 1], euler[:, 2]
    sp, cp, st, ct, ss, cs = np.sin(phi), np.cos(phi), np.sin(th), np.cos(th), np.sin(psi), np.cos(psi)
    return np.column_stack((cs * st * cp + ss * sp, ss * st * cp - cs * sp, ct * cp))


# ----------------------------------------------------------------------------- thrust and drag

@dataclass(frozen=True)
class ThrustFit:
    hover_thrust: float     # normalised thrust that holds the vehicle's weight
    accel_gain_m_s2: float  # vertical acceleration per unit of normalised thrust
    lag: LagFit             # thrust command -> vertical acceleration


THRUST_FILTER_S = 0.05
# What a thrust fit must explain. PX4 SIH's vertical velocity estimate answers the pulses with
# R^2 0.64-0.79 over four missions (not a clean delayed lag: the EKF's own fusion is in it,
# and no filter on both sides raised it), while the hover thrust came out 0.487-0.494 in all
# four (MPC_THR_HOVER 0.5): 0.6, below that, still refuses a vehicle that does not answer.
THRUST_MIN_R2 = 0.6


def fit_thrust(t_s, thrust, euler, vz, g_m_s2: float, eval_mask=None) -> ThrustFit:
    """The vertical part of the thrust sent (T cos phi cos theta) against the vertical
    acceleration it gave (the velocity's derivative): a = K L(T_v)(t - d) - g'; hover = g'/K."""
    t_s = np.asarray(t_s, dtype=float)
    tv = np.asarray(thrust, dtype=float) * np.cos(euler[:, 0]) * np.cos(euler[:, 1])
    az = derivative(t_s, vz)
    # The derivative of an estimated velocity is mostly noise at 100 Hz (PX4 SIH: R^2 0.48 raw,
    # 0.80 so filtered): the same first-order filter on the command and on the answer leaves the
    # delay, lag and gain between them as they were (the model is linear), and keeps the noise out.
    tv, az = _low_pass(t_s, tv, THRUST_FILTER_S), _low_pass(t_s, az, THRUST_FILTER_S)
    lag = fit_lag(t_s, tv, az, "thrust", eval_mask=eval_mask, min_gain=1.0, min_r2=THRUST_MIN_R2)
    hover = -lag.offset / lag.gain
    if not (0.02 <= hover <= 0.98) or abs(-lag.offset - g_m_s2) > 0.3 * g_m_s2:
        raise FitRefused(f"thrust: the fit puts the hover thrust at {hover:.3g} and gravity at "
                         f"{-lag.offset:.3g} m/s^2 (expected {g_m_s2:g}): not a thrust response")
    return ThrustFit(float(hover), lag.gain, lag)


@dataclass(frozen=True)
class DragFit:
    per_s: float      # kf/m: the drag deceleration per unit of speed [1/s]
    bias_m_s2: float  # a steady push with no speed (wind, a trim error) [m/s^2]
    speed_m_s: float  # RMS speed of the samples it used: what it was measured at
    quality: Quality


def fit_drag(v, a_thrust, a_meas, axis: str, min_speed_m_s: float = 0.2) -> DragFit:
    """a_thrust - a_meas = (kf/m) v + bias over constant-velocity samples (and hovering ones):
    what the thrust pushed that the motion did not show went into the air."""
    v, r = np.asarray(v, dtype=float), np.asarray(a_thrust, dtype=float) - np.asarray(a_meas, dtype=float)
    ok = np.isfinite(v) & np.isfinite(r)
    v, r = v[ok], r[ok]
    if len(v) < 50 or float(np.max(np.abs(v), initial=0.0)) < min_speed_m_s:
        raise FitRefused(f"drag {axis}: no constant-velocity leg faster than {min_speed_m_s:g} m/s "
                         f"({len(v)} samples)")
    A = np.column_stack((v, np.ones_like(v)))
    (kf, bias), *_ = np.linalg.lstsq(A, r, rcond=None)
    q = _quality(r, r - A @ np.array((kf, bias)))
    if kf < -0.02:
        raise FitRefused(f"drag {axis}: the fit gives a negative drag ({kf:.3g} 1/s): the legs "
                         f"were not at constant velocity, or the thrust is misread")
    return DragFit(max(0.0, float(kf)), float(bias), float(np.sqrt(np.mean(v ** 2))), q)


# ----------------------------------------------------------------------------- the estimate

BANDS_HZ = ((0.0, 0.1), (0.1, 1.0), (1.0, 10.0))


@dataclass(frozen=True)
class EstimateFit:
    velocity_lag_s: float        # > 0: the velocity estimate lags the position's derivative
    velocity_rms_m_s: float      # RMS of velocity - d(position)/dt after that lag
    velocity_slow_m_s: float     # ... of its part slower than 1 s: what a velocity blend fixes
    wander_rms_m: float          # RMS of the wander (estimate - truth, or - integrated velocity)
    wander_bands_m: tuple        # RMS in BANDS_HZ
    source: str                  # "truth" or "velocity"
    samples: int


def band_rms(t_s, x, bands=BANDS_HZ) -> tuple:
    """RMS of x (mean and trend removed) in each frequency band, from its spectrum (Parseval)."""
    t_s, x = np.asarray(t_s, dtype=float), np.asarray(x, dtype=float)
    i = distinct(t_s)
    t_s, x = t_s[i], x[i]
    dt = float(np.median(np.diff(t_s)))
    g = np.arange(t_s[0], t_s[-1], dt)
    xi = np.interp(g, t_s, x)
    xi = xi - np.polyval(np.polyfit(g - g[0], xi, 1), g - g[0])
    spec = np.fft.rfft(xi)
    f = np.fft.rfftfreq(len(xi), dt)
    power = np.abs(spec) ** 2 / len(xi) ** 2
    power[1:] *= 2.0
    return tuple(float(math.sqrt(np.sum(power[(f >= lo) & (f < hi)]))) for lo, hi in bands)


def _low_pass(t_s, x, tau_s):
    out = np.empty_like(x)
    y = x[0]
    for k in range(len(x)):
        if k:
            y += (x[k] - y) * (1.0 - math.exp(-(t_s[k] - t_s[k - 1]) / tau_s))
        out[k] = y
    return out


def fit_estimate(t_s, pos, vel, truth=None) -> EstimateFit:
    """The estimate's character from position (N, 3) and velocity (N, 3) on the vehicle's
    clock: the velocity's lag behind the position's derivative and their disagreement, and the
    wander (against the truth when there is one; else the position against the integrated
    velocity, which only sees what the two disagree on)."""
    t_s = np.asarray(t_s, dtype=float)
    pos, vel = np.asarray(pos, dtype=float), np.asarray(vel, dtype=float)
    i = distinct(t_s)  # one sample per telemetry message
    t_s, pos, vel = t_s[i], pos[i], vel[i]
    truth = None if truth is None else np.asarray(truth, dtype=float)[i]
    if len(t_s) < 200:
        raise FitRefused(f"estimate: {len(t_s)} samples (200 needed)")
    dp = np.column_stack([derivative(t_s, pos[:, i]) for i in range(3)])
    lags = np.arange(-0.1, 0.1001, 0.002)
    errs = []
    for lag in lags:
        vs = np.column_stack([np.interp(t_s - lag, t_s, dp[:, i]) for i in range(3)])
        errs.append(float(np.mean((vel[20:-20] - vs[20:-20]) ** 2)))
    lag = round(float(lags[int(np.argmin(errs))]), 4)  # (the grid's own rounding off)
    vs = np.column_stack([np.interp(t_s - lag, t_s, dp[:, i]) for i in range(3)])
    dv = (vel - vs)[20:-20]
    slow = np.column_stack([_low_pass(t_s[20:-20], dv[:, i], 1.0) for i in range(3)])
    if truth is not None and np.all(np.isfinite(truth)):
        off, source = pos - truth, "truth"
    else:
        integ = np.cumsum(np.vstack([np.zeros(3), 0.5 * (vel[1:] + vel[:-1]) * np.diff(t_s)[:, None]]), axis=0)
        off, source = pos - pos[0] - integ, "velocity"
        # a steady disagreement integrates to a ramp: the velocity's bias (velocity_slow), not
        # the position's wander (ArduCopter SITL's 24 mm/s read as 430 mm of "wander" over 64 s)
        tt = t_s - t_s[0]
        off = off - np.outer(tt, np.polyfit(tt, off, 1)[0])
    off = off - off.mean(axis=0)
    bands = np.array([band_rms(t_s, off[:, i]) for i in range(3)])  # (3 axes, bands)
    return EstimateFit(lag, float(np.sqrt(np.mean(np.sum(dv ** 2, axis=1)))),
                       float(np.sqrt(np.mean(np.sum(slow ** 2, axis=1)))),
                       float(np.sqrt(np.mean(np.sum(off ** 2, axis=1)))),
                       tuple(float(math.sqrt(np.sum(bands[:, j] ** 2))) for j in range(bands.shape[1])),
                       source, len(t_s))


def response(t_s, u, fit: LagFit, with_offset: bool = True) -> np.ndarray:
    """The fitted model's output at t_s for input u held from each t_s."""
    t_s, u = np.asarray(t_s, dtype=float), np.asarray(u, dtype=float)
    g, ug = held_on_grid(t_s, u)
    x = lag_filter(ug, np.array([fit.tau_s]))[0]
    if fit.tau2_s > 0:
        x = lag_filter(x, np.array([fit.tau2_s]))[0]
    pos = np.rint((t_s - g[0]) / GRID_S).astype(int) - int(round(fit.delay_s / GRID_S))
    return fit.gain * x[np.clip(pos, 0, None)] + (fit.offset if with_offset else 0.0)
