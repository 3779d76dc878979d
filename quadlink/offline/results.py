"""What a flight gives back, the same whichever engine flew it: the log (LOG_FIELDS -> array)
and the metrics dict (quadlink.base.metrics plus what was flown)."""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from quadlink.base.metrics import compute_metrics, estimate_bounds, true_drag_targets

LOG_FIELDS = ("t", "x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi",
              "phi_dot", "theta_dot", "psi_dot",
              "x_ref", "y_ref", "z_ref", "yaw_ref", "err_m",
              "thrust_n", "mx_nm", "my_nm", "mz_nm",
              "phi_d", "theta_d", "psi_d", "p_d", "q_d", "r_d",
              "c1_x", "c1_y", "c1_z", "c1_phi", "c1_theta", "c1_psi",
              "rho_x", "rho_y", "rho_z", "rho_phi", "rho_theta", "rho_psi", "saturated",
              "bias_x", "bias_y", "bias_z", "bias_phi", "bias_theta", "bias_psi")
NAN6 = (math.nan,) * 6
_COL = {f: i for i, f in enumerate(LOG_FIELDS)}


@dataclass
class SimResult:
    metrics: dict
    log: dict  # LOG_FIELDS -> numpy array

    def to_json(self) -> dict:
        return self.metrics

    def __iter__(self):  # metrics, log = fly(...)
        return iter((self.metrics, self.log))


def log_from_columns(cols: np.ndarray) -> dict:
    """LOG_FIELDS -> array from a (len(LOG_FIELDS), n) array whose err_m row is filled here,
    as the tracking error |p - p_ref|."""
    out = {name: cols[i] for i, name in enumerate(LOG_FIELDS)}
    d = np.column_stack([cols[1] - cols[13], cols[2] - cols[14], cols[3] - cols[15]])
    out["err_m"] = np.sqrt(np.sum(d ** 2, axis=1))
    return out


def finish(controller_name: str, scn, ctrl, cols: np.ndarray, dt_ctrl: float, crash: str | None,
           wall0: float) -> SimResult:
    """The SimResult of a flight whose control ticks are the columns of `cols` (one row per
    LOG_FIELDS entry, C-contiguous: each field a contiguous array)."""
    cols = np.ascontiguousarray(cols)
    log = log_from_columns(cols)
    tm = scn.timing
    met = compute_metrics(log["t"], log["err_m"],
                          np.column_stack([log["mx_nm"], log["my_nm"], log["mz_nm"]]),
                          log["thrust_n"], steady_from_s=tm.steady_from_s,
                          crashed=crash is not None)
    n = cols.shape[1]
    c1, rho, bias = (cols[_COL[f]:_COL[f] + 6, -1].tolist() if n else None
                     for f in ("c1_x", "rho_x", "bias_x"))
    metrics = {
        "controller": controller_name,
        "scenario": scn.name,
        "switch": getattr(getattr(ctrl, "gains", None), "switch", None),
        "duration_s": float(log["t"][-1] + dt_ctrl) if n else 0.0,
        **met,
        "estimates": {"c1_hat": c1 if c1 and not math.isnan(c1[0]) else None,
                      "rho": rho if rho and not math.isnan(rho[0]) else None},
        "estimate_bounds": estimate_bounds(getattr(ctrl, "gains", None)),
        "true_drag_over_inertia": true_drag_targets(scn),
        # beside "estimates" (whose keys are the paper's): absmc-bias's b_hat, and what it
        # should learn where the scenario knows it (Scenario.bias_targets)
        "bias_estimates": bias if bias and not math.isnan(bias[0]) else None,
        "true_bias": scn.bias_targets(),
        "crash": crash,
        "wall_s": time.perf_counter() - wall0,
    }
    return SimResult(metrics, log)
