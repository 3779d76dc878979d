"""A sweep's figures: the CDF of steady RMS error per controller on one plot, and the steady
error against each sampled quantity (which parameter breaks whom)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from quadlink.offline.plots import _plt, _save

from .summary import columns, steady_error


def plot_cdf(table, spec, path, threshold_m: float) -> Path:
    """Fraction of flights whose steady RMS error is at most x. A flight with no steady window
    never arrives, so a curve can end below 1."""
    plt = _plt()
    cols = columns(table)
    err = steady_error(cols)
    fig, ax = plt.subplots(figsize=(8, 5))
    for c in spec.controllers:
        e = np.sort(err[cols["controller"] == c])
        if not len(e):
            continue
        frac = np.arange(1, len(e) + 1) / len(e)
        fin = np.isfinite(e)
        ax.step(np.maximum(e[fin], 1e-5), frac[fin], where="post", label=f"{c} ({len(e)} flights)")
    ax.axvline(threshold_m, color="k", ls="--", lw=0.8, label=f"threshold {1000 * threshold_m:g} mm")
    ax.set_xscale("log")
    ax.set_xlabel("steady RMS position error [m]")
    ax.set_ylabel("fraction of flights")
    ax.set_ylim(0.0, 1.02)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    ax.set_title(f"Sweep {spec.name}: steady error CDF")
    return _save(fig, path)


def plot_parameters(table, spec, path, threshold_m: float) -> Path:
    """One panel per sampled quantity: each flight's steady error against its value; flights
    with no steady window drawn at the top edge as crosses."""
    plt = _plt()
    cols = columns(table)
    err = steady_error(cols)
    kinds = {c: d.kind for c, d in spec.vary if d.kind != "fixed"}
    qs = list(kinds) or ["flight_id"]
    ncol = min(3, len(qs))
    nrow = math.ceil(len(qs) / ncol)
    height_in = 3.2 * nrow
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, height_in), squeeze=False, sharey=True)
    finite = err[np.isfinite(err)]
    top = max(float(finite.max()) * 2.0 if len(finite) else 1.0, threshold_m * 10)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, q in enumerate(qs):
        ax = axes[k // ncol][k % ncol]
        for i, c in enumerate(spec.controllers):
            sel = cols["controller"] == c
            x, e = cols[q][sel].astype(float), err[sel]
            fin = np.isfinite(e)
            ax.scatter(x[fin], np.maximum(e[fin], 1e-5), s=6, alpha=0.5, color=colors[i % len(colors)],
                       label=c if k == 0 else None)
            if (~fin).any():
                ax.scatter(x[~fin], np.full((~fin).sum(), top), marker="x", s=14, color=colors[i % len(colors)])
        ax.axhline(threshold_m, color="k", ls="--", lw=0.8)
        ax.set_yscale("log")
        if kinds.get(q) == "loguniform":
            ax.set_xscale("log")
        ax.set_xlabel(q, fontsize=8)
        ax.grid(True, which="both", alpha=0.3)
        if k % ncol == 0:
            ax.set_ylabel("steady RMS [m]", fontsize=8)
    for k in range(len(qs), nrow * ncol):
        axes[k // ncol][k % ncol].set_visible(False)
    fig.suptitle(f"Sweep {spec.name}: steady error against each sampled quantity "
                 f"(dashed: {1000 * threshold_m:g} mm; x: no steady window)", fontsize=10, y=0.995)
    fig.legend(loc="upper center", ncol=len(spec.controllers), fontsize=8, markerscale=2,
               bbox_to_anchor=(0.5, 1.0 - 0.3 / height_in))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 1.0 - 0.55 / height_in))  # room for title and legend
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def figures(table, spec, out_dir, threshold_m: float) -> list[Path]:
    out = Path(out_dir)
    return [plot_cdf(table, spec, out / "cdf.png", threshold_m),
            plot_parameters(table, spec, out / "error_vs_parameters.png", threshold_m)]
