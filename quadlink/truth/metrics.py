"""The truth-scored figures, one formula for the live truth (quadlink.companion.truth) and for
a truth log (`quadlink score`): over the steady window, on the rows with truth, the tracking
error measured on the truth (`truth_steady_rms_m`, its max) and the estimate's error
(estimate minus truth: `estimate_vs_truth_rms_m`, its mean per axis NWU); and the same two
in the horizontal alone (`..._xy_m`: PX4 SIH's height estimate sits 0.3-1.1 m off its truth,
different each mission, which the 3-D figures are then mostly made of)."""
from __future__ import annotations

import numpy as np

KEYS = ("truth_steady_rms_m", "truth_steady_max_m", "estimate_vs_truth_rms_m", "estimate_vs_truth_mean_m",
        "truth_steady_rms_xy_m", "estimate_vs_truth_rms_xy_m")


def truth_figures(t, est, ref, tru, steady_from_s: float) -> dict:
    """t: (n,) trajectory time [s]; est, ref, tru: (n, 3) NWU [m] in the estimate's frame
    (tru NaN where there is no truth). All None with fewer than two steady rows with truth."""
    out = dict.fromkeys(KEYS)
    t = np.asarray(t, dtype=float)
    tru, est, ref = (np.asarray(a, dtype=float).reshape(-1, 3) for a in (tru, est, ref))
    w = (t >= steady_from_s) & np.all(np.isfinite(tru), axis=1)
    if w.sum() < 2:
        return out
    err = np.linalg.norm(tru[w] - ref[w], axis=1)
    diff = est[w] - tru[w]
    err_xy = tru[w, :2] - ref[w, :2]
    out.update(truth_steady_rms_m=float(np.sqrt(np.mean(err ** 2))), truth_steady_max_m=float(err.max()),
               estimate_vs_truth_rms_m=float(np.sqrt(np.mean(np.sum(diff ** 2, axis=1)))),
               estimate_vs_truth_mean_m=[float(v) for v in diff.mean(axis=0)],
               truth_steady_rms_xy_m=float(np.sqrt(np.mean(np.sum(err_xy ** 2, axis=1)))),
               estimate_vs_truth_rms_xy_m=float(np.sqrt(np.mean(np.sum(diff[:, :2] ** 2, axis=1)))),
               truth_steady_rows=int(w.sum()))
    return out
