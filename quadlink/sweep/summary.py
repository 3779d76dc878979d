"""What a sweep shows: per controller the success rate, the steady-RMS percentiles and the
divergences; which sampled quantity breaks whom; the worst flights.

A flight succeeds when it did not diverge and its steady RMS error is at most the threshold.
Percentiles are over every flight (the empirical quantile, no interpolation): a flight that
crashed before its steady window has an infinite steady error, written null in JSON. A sample
too small for a percentile (it is the maximum) or for the sensitivity ranking gets a note.
"""
from __future__ import annotations

import math

import numpy as np

QUANTILES = (("p50", 0.50), ("p90", 0.90), ("p99", 0.99))
WORST = 10

# `breaks on` ranks quantities by the difference of success between their lowest and highest
# quarters. With no effect at all, that difference has a standard error of
# sqrt(r (1 - r) (1/n_low + 1/n_high)) (r: the two quarters' pooled rate), and the largest of
# some 20 quantities' differences passes 3 of those by chance only about 5 % of the time
# (Bonferroni: 0.05 / 20, two-sided, is z = 3.0). Below that the ranking is noise.
BREAKS_ON_MIN_Z = 3.0


def flights_for(p: float) -> int:
    """Fewest flights for which the empirical p-quantile (inverted CDF: the ceil(p n)-th
    smallest) is not the maximum: n >= 1 / (1 - p), so 100 for p99, 10 for p90."""
    return math.ceil(1.0 / (1.0 - p) - 1e-9)


def columns(table) -> dict[str, np.ndarray]:
    return {name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names}


def steady_error(cols) -> np.ndarray:
    """Steady RMS [m] with a missing one (no steady window) as +inf."""
    e = cols["steady_rms_error_m"].astype(float)
    return np.where(np.isnan(e), np.inf, e)


def success_mask(cols, threshold_m: float) -> np.ndarray:
    return (~cols["diverged"].astype(bool)) & (steady_error(cols) <= threshold_m)


def _finite(v):
    v = float(v)
    return v if math.isfinite(v) else None


def _ranks(a: np.ndarray) -> np.ndarray:
    """1-based ranks, ties given their average rank (scipy.stats.rankdata's default: the
    same floats, all integers or halves)."""
    order = np.argsort(a, kind="mergesort")
    s = a[order]
    new = np.r_[True, s[1:] != s[:-1]]
    dense = np.cumsum(new)
    start = np.r_[np.nonzero(new)[0], len(a)]
    out = np.empty(len(a))
    out[order] = 0.5 * (start[dense] + start[dense - 1] + 1)
    return out


def _spearman(x: np.ndarray, y: np.ndarray) -> float | None:
    """Spearman's rank correlation, as scipy.stats.spearmanr computes it (Pearson's on the
    ranks, np.corrcoef): written out so that a sweep's summary does not import scipy.stats
    (~0.5 s of every `quadlink sweep`)."""
    if len(x) < 3 or np.all(x == x[0]) or np.isnan(x).any():
        return None
    # ranks only: a flight with no steady window ranks above every finite error
    y = np.where(np.isfinite(y), y, 1e300)
    if np.all(y == y[0]):
        return None
    return _finite(np.corrcoef(np.stack([_ranks(x), _ranks(y)], axis=1), rowvar=False)[1, 0])


def sensitivity(cols, sel: np.ndarray, quantities, ok: np.ndarray) -> dict:
    """Per sampled quantity: the success rate in its lowest and highest quarter of values and
    the rank correlation of the value with the steady error."""
    out = {}
    err = steady_error(cols)[sel]
    for q in quantities:
        x = cols[q][sel].astype(float)
        if len(x) < 4 or np.all(x == x[0]):
            continue
        lo, hi = np.quantile(x, 0.25), np.quantile(x, 0.75)
        low, high = x <= lo, x >= hi
        out[q] = {"success_low_quarter": float(ok[sel][low].mean()) if low.any() else None,
                  "success_high_quarter": float(ok[sel][high].mean()) if high.any() else None,
                  "low_quarter_max": float(lo), "high_quarter_min": float(hi),
                  "spearman": _spearman(x, err), "z": _z(ok[sel][low], ok[sel][high])}
    return out


def _z(low: np.ndarray, high: np.ndarray) -> float | None:
    """The quarters' difference of success in standard errors of a no-effect difference."""
    if not (len(low) and len(high)):
        return None
    r = (low.sum() + high.sum()) / (len(low) + len(high))
    se = math.sqrt(r * (1.0 - r) * (1.0 / len(low) + 1.0 / len(high)))
    d = abs(float(low.mean()) - float(high.mean()))
    return d / se if se > 0 else (0.0 if d == 0 else math.inf)


def breaker(sens: dict) -> str | None:
    """The quantity whose low and high quarters differ most in success rate (ties: the one
    more strongly rank-correlated with the error)."""
    best, key = None, (0.0, 0.0)
    for q, s in sens.items():
        a, b = s["success_low_quarter"], s["success_high_quarter"]
        if a is None or b is None:
            continue
        k = (abs(a - b), abs(s["spearman"] or 0.0))
        if k > key:
            best, key = q, k
    return best if key[0] > 0 else None


def summarize(table, spec, threshold_m: float | None = None) -> dict:
    threshold = spec.success_steady_rms_m if threshold_m is None else threshold_m
    cols = columns(table)
    ok = success_mask(cols, threshold) if table.num_rows else np.zeros(0, bool)
    err = steady_error(cols) if table.num_rows else np.zeros(0)
    quantities = [c for c, d in spec.vary if d.kind != "fixed"]
    per = {}
    for c in spec.controllers:
        sel = cols["controller"] == c if table.num_rows else np.zeros(0, bool)
        n = int(sel.sum())
        e = err[sel]
        s = {"flights": n, "success": int(ok[sel].sum()),
             "success_rate": float(ok[sel].mean()) if n else None,
             **{k: (_finite(np.quantile(e, p, method="inverted_cdf")) if n else None) for k, p in QUANTILES},
             "max": _finite(e.max()) if n else None,
             "diverged": int(cols["diverged"][sel].sum()) if n else 0,
             "crashed": int(cols["crashed"][sel].sum()) if n else 0,
             "errors": int(sum(x is not None for x in cols["error"][sel])) if n else 0}
        if n:
            s["sensitivity"] = sensitivity(cols, sel, quantities, ok)
            s["breaks_on"] = breaker(s["sensitivity"])
            z = s["sensitivity"][s["breaks_on"]]["z"] if s["breaks_on"] else None
            s["breaks_on_noise"] = z is not None and z < BREAKS_ON_MIN_Z
            s["quantiles_at_max"] = [k for k, p in QUANTILES if n < flights_for(p)]
        per[c] = s
    worst = []
    if table.num_rows:
        order = np.lexsort((cols["flight_id"], -np.nan_to_num(err, posinf=np.finfo(float).max)))
        for k in order[:WORST]:
            worst.append({"flight_id": int(cols["flight_id"][k]), "controller": str(cols["controller"][k]),
                          "steady_rms_error_m": _finite(err[k]), "diverged": bool(cols["diverged"][k]),
                          "crash": cols["crash"][k], "error": cols["error"][k],
                          **{q: float(cols[q][k]) for q in spec.columns}})
    flights = len(set(cols["flight_id"].tolist())) if table.num_rows else 0
    return {"sweep": spec.name, "base_scenario": spec.base_scenario, "flights": flights,
            "flights_planned": spec.flights, "seed": spec.seed, "threshold_m": threshold,
            "controllers": per, "worst": worst, "notes": notes(per)}


def notes(per: dict) -> list[str]:
    """What a small sample cannot show: a percentile that is the maximum, a ranking that is
    noise."""
    out = []
    at_max = sorted({k for s in per.values() for k in s.get("quantiles_at_max", ())},
                    key=[k for k, _ in QUANTILES].index)
    if at_max:
        n = min(s["flights"] for s in per.values() if s.get("quantiles_at_max"))
        need = ", ".join(f"{k} {flights_for(p)}" for k, p in QUANTILES if k in at_max)
        out.append(f"{' and '.join(at_max)} of {n} flights per controller {'is' if len(at_max) == 1 else 'are'} "
                   f"the maximum, not a percentile (flights needed: {need})")
    noisy = [c for c, s in per.items() if s.get("breaks_on_noise")]
    if noisy:
        out.append(f"'breaks on' of {', '.join(noisy)} is within noise: the success rates of the "
                   f"lowest and highest quarters differ by less than {BREAKS_ON_MIN_Z:g} standard "
                   f"errors, as one of many quantities does by chance; fly more flights to rank them")
    return out


def _mm(v) -> str:
    return "inf" if v is None else f"{1000.0 * v:.1f}"


def text(summary: dict) -> str:
    th = summary["threshold_m"]
    lines = [f"sweep {summary['sweep']} on {summary['base_scenario']}: {summary['flights']} of "
             f"{summary['flights_planned']} flights, success = steady RMS <= {1000 * th:g} mm and no divergence",
             f"{'controller':<12} {'success':>8} {'p50':>8} {'p90':>8} {'p99':>8} {'max':>8} "
             f"{'diverged':>8} {'crashed':>7}  breaks on (success low -> high quarter)",
             f"{'':<12} {'[%]':>8} {'[mm]':>8} {'[mm]':>8} {'[mm]':>8} {'[mm]':>8}"]
    for c, s in summary["controllers"].items():
        if not s["flights"]:
            lines.append(f"{c:<12} {'-':>8}")
            continue
        b = s.get("breaks_on")
        why = "-"
        if b:
            q = s["sensitivity"][b]
            why = (f"{b} ({100 * q['success_low_quarter']:.0f}% -> {100 * q['success_high_quarter']:.0f}%"
                   + ("; noise?)" if s.get("breaks_on_noise") else ")"))
        err = f"  ({s['errors']} raised)" if s["errors"] else ""
        lines.append(f"{c:<12} {100 * s['success_rate']:8.1f} {_mm(s['p50']):>8} {_mm(s['p90']):>8} "
                     f"{_mm(s['p99']):>8} {_mm(s['max']):>8} {s['diverged']:8d} {s['crashed']:7d}  {why}{err}")
    lines += [f"note: {n}" for n in summary.get("notes", ())]
    if summary["worst"]:
        lines.append("worst flights (flight id, controller, steady RMS):")
        lines += [f"  #{w['flight_id']:<6} {w['controller']:<12} {_mm(w['steady_rms_error_m']):>9} mm"
                  + ("  diverged" if w["diverged"] else "") + (f"  ({w['crash']})" if w["crash"] else "")
                  + (f"  [{w['error']}]" if w["error"] else "")
                  for w in summary["worst"]]
    return "\n".join(lines)
