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
        es, ms = e[w], mom[w]
        span = float(t[w][-1] - t[w][0])
        out["steady_rms_error_m"] = _rms(es)
        out["steady_max_error_m"] = float(np.max(es))
        tv = float(np.sum(np.abs(np.diff(ms, axis=0))))
        out["chattering"] = tv / span if span > 0 else None
        out["effort"] = float(np.sqrt(np.mean(np.sum(ms * ms, axis=1))))
        out["thrust_rms_n"] = _rms(thr[w])
    max_e = float(np.max(e)) if len(e) else 0.0
    out["diverged"] = bool(crashed or not finite or max_e > DIVERGED_ERROR_M
                           or (out["steady_rms_error_m"] is None))
    return out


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
