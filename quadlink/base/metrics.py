"""Flight metrics, the same for an offline simulation and a MAVLink flight, so the two compare.

steady_*: over t >= steady_from_s. chattering: total variation of the three body moments per
second over the steady window [N m/s]. effort: RMS of the body moment vector over the steady
window [N m]; thrust_rms_n beside it.
"""
from __future__ import annotations

import math

import numpy as np

DIVERGED_ERROR_M = 5.0  # a tracking error this large means the flight has left the track


def compute_metrics(t_s, err_m, moments_nm, thrust_n, *, steady_from_s: float = 10.0,
                    crashed: bool = False) -> dict:
    t = np.asarray(t_s, dtype=float)
    e = np.asarray(err_m, dtype=float)
    mom = np.asarray(moments_nm, dtype=float).reshape(-1, 3) if len(t) else np.zeros((0, 3))
    thr = np.asarray(thrust_n, dtype=float)
    finite = bool(np.all(np.isfinite(e))) and bool(np.all(np.isfinite(mom)))
    out = {"rms_error_m": _rms(e), "steady_rms_error_m": None, "steady_max_error_m": None,
           "chattering": None, "effort": None, "thrust_rms_n": None}
    w = t >= steady_from_s
    if w.sum() >= 2:
        es = e[w]
        out["steady_rms_error_m"] = _rms(es)
        out["steady_max_error_m"] = float(np.max(es))
        out["chattering"], out["effort"] = chatter_and_effort(t, mom, steady_from_s=steady_from_s)
        out["thrust_rms_n"] = _rms(thr[w])
    max_e = float(np.max(e)) if len(e) else 0.0
    out["diverged"] = bool(crashed or not finite or max_e > DIVERGED_ERROR_M
                           or (out["steady_rms_error_m"] is None))
    return out


def chatter_and_effort(t_s, values, *, steady_from_s: float) -> tuple[float | None, float | None]:
    """Over t >= steady_from_s: the total variation of a vector signal's components per
    second (its unit per second), and the RMS of its norm (its unit). (None, None) with
    fewer than two samples there."""
    t = np.asarray(t_s, dtype=float)
    v = np.asarray(values, dtype=float).reshape(len(t), -1)
    w = t >= steady_from_s
    if w.sum() < 2:
        return None, None
    vs = v[w]
    span = float(t[w][-1] - t[w][0])
    tv = float(np.sum(np.abs(np.diff(vs, axis=0))))
    return (tv / span if span > 0 else None), float(np.sqrt(np.mean(np.sum(vs * vs, axis=1))))


def _rms(x) -> float | None:
    x = np.asarray(x, dtype=float)
    if x.size == 0:
        return None
    return float(math.sqrt(float(np.mean(x * x))))


def true_drag_targets(scn) -> dict:
    """What the drag estimates should learn in scenario `scn` (its true vehicle): kf/m per
    position axis and ka/I per attitude axis."""
    v = scn.true_vehicle
    return {"position": [v.kfx_n_s_m / v.mass_kg, v.kfy_n_s_m / v.mass_kg, v.kfz_n_s_m / v.mass_kg],
            "attitude": [v.kax_nm_s2 / v.ixx_kg_m2, v.kay_nm_s2 / v.iyy_kg_m2, v.kaz_nm_s2 / v.izz_kg_m2]}


def estimate_bounds(gains) -> dict:
    """The projection bounds of a controller's adaptive estimates (docs/paper.md, departure 7),
    as [low, high] per axis x, y, z, phi, theta, psi: an estimate printed at one of them is the
    bound, not a learnt value. Only the estimates the gains bound are keyed."""
    out = {}
    if hasattr(gains, "c1_max_pos_m_s2"):
        out["c1_hat"] = [[0.0, float(v)] for v in (*gains.c1_max_pos_m_s2, *gains.c1_max_att_rad_s2)]
    if hasattr(gains, "rho_max_pos_1_s"):
        pos = [float(gains.rho_min_pos_1_s), float(gains.rho_max_pos_1_s)]
        att = [float(gains.rho_min_att_1_rad), float(gains.rho_max_att_1_rad)]
        out["rho"] = [pos] * 3 + [att] * 3
    if hasattr(gains, "bias_max_pos_m_s2"):
        out["bias"] = [[-float(v), float(v)] for v in (*gains.bias_max_pos_m_s2, *gains.bias_max_att_rad_s2)]
    return out


def at_bound(value: float, bound) -> bool:
    """Whether an estimate sits on its projection bound (the projection clamps exactly)."""
    lo, hi = bound
    tol = 1e-9 * max(1.0, abs(lo), abs(hi))
    return abs(value - lo) <= tol or abs(value - hi) <= tol
