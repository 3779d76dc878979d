"""Figures shared by `simulate --plot`, `compare --plot-dir` and `quadlink plot LOG_DIR`.

Every function takes flight logs as dicts of arrays keyed by quadlink.offline.simulate.LOG_FIELDS
(the CSV columns of a flight log are the same names), so offline runs and MAVLink flights
draw identically.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np


def _plt():
    import matplotlib
    matplotlib.use("Agg")  # files only: no display on a companion computer or in CI
    import matplotlib.pyplot as plt
    return plt


def figure_set(logs: dict[str, dict], out_dir: Path | str, *, title: str = "",
               targets: dict | None = None) -> list[Path]:
    """logs: label -> log dict. Writes path_3d.png, error.png, commands.png, estimates.png."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return [plot_path(logs, out / "path_3d.png", title),
            plot_error(logs, out / "error.png", title),
            plot_commands(logs, out / "commands.png", title),
            plot_estimates(logs, out / "estimates.png", title, targets)]


def plot_path(logs, path, title=""):
    plt = _plt()
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    first = next(iter(logs.values()))
    ax.plot(first["x_ref"], first["y_ref"], first["z_ref"], "k--", lw=1.2, label="reference")
    for label, log in logs.items():
        ax.plot(log["x"], log["y"], log["z"], lw=1.0, label=label)
    ax.set_xlabel("x north [m]")
    ax.set_ylabel("y west [m]")
    ax.set_zlabel("z up [m]")
    ax.set_title(f"Path against reference {title}".strip())
    ax.legend(loc="upper left", fontsize=8)
    return _save(fig, path)


def plot_error(logs, path, title=""):
    plt = _plt()
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for label, log in logs.items():
        axes[0].plot(log["t"], log["err_m"], lw=1.0, label=label)
        axes[1].semilogy(log["t"], np.maximum(log["err_m"], 1e-6), lw=1.0, label=label)
    axes[0].set_ylabel("position error [m]")
    axes[1].set_ylabel("position error [m] (log)")
    axes[1].set_xlabel("t [s]")
    axes[0].legend(fontsize=8)
    axes[0].set_title(f"Tracking error {title}".strip())
    for a in axes:
        a.grid(True, alpha=0.3)
    return _save(fig, path)


def plot_commands(logs, path, title=""):
    plt = _plt()
    fig, axes = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
    names = (("thrust_n", "u1 thrust [N]"), ("mx_nm", "u2 roll moment [N m]"),
             ("my_nm", "u3 pitch moment [N m]"), ("mz_nm", "u4 yaw moment [N m]"))
    for label, log in logs.items():
        for a, (key, _) in zip(axes, names):
            a.plot(log["t"], log[key], lw=0.8, label=label)
    for a, (_, ylabel) in zip(axes, names):
        a.set_ylabel(ylabel, fontsize=8)
        a.grid(True, alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[0].set_title(f"Thrust and moments {title}".strip())
    axes[-1].set_xlabel("t [s]")
    return _save(fig, path)


def plot_targets(metrics: dict | None) -> dict | None:
    """The truth lines of the estimates figure from a flight's metrics: the drag targets and,
    where the scenario knows it, the bias truth (its disturbance's constant part and kf w / m
    of a steady wind)."""
    if not metrics:
        return None
    out = dict(metrics.get("true_drag_over_inertia") or {})
    if metrics.get("true_bias"):
        out["bias"] = metrics["true_bias"]
    return out or None


ESTIMATE_PANELS = (("rho_x", "rho_y", "rho_z"), ("rho_phi", "rho_theta", "rho_psi"),
                   ("bias_x", "bias_y", "bias_z"), ("bias_phi", "bias_theta", "bias_psi"),
                   ("c1_x", "c1_y", "c1_z", "c1_phi", "c1_theta", "c1_psi"))


def plot_estimates(logs, path, title="", targets=None):
    """Adaptive estimates rho and b_hat against their true values (dashed), and c1_hat. The
    bias panels appear when a log has bias estimates (absmc-bias)."""
    plt = _plt()

    def has(key):
        return any(key in log and np.any(np.isfinite(log[key])) for log in logs.values())

    panels = [keys for keys in ESTIMATE_PANELS if not keys[0].startswith("bias_") or has(keys[0])]
    fig, axes = plt.subplots(len(panels), 1, figsize=(9, 2.7 * len(panels)), sharex=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    drew = False
    for i, (label, log) in enumerate(logs.items()):
        c = colors[i % len(colors)]
        for ax_i, keys in enumerate(panels):
            for j, key in enumerate(keys):
                y = log.get(key)
                if y is None or not np.any(np.isfinite(y)):
                    continue
                drew = True
                axes[ax_i].plot(log["t"], y, color=c, lw=0.9, alpha=1.0 - 0.25 * (j % 3),
                                label=f"{label} {key}")
    targets = targets or {}
    truth = {("rho_x",): (targets.get("position", []), "true kf/m"),
             ("rho_phi",): (targets.get("attitude", []), "true ka/I"),
             ("bias_x",): ((targets.get("bias") or {}).get("position", []), "constant part + kf w/m"),
             ("bias_phi",): ((targets.get("bias") or {}).get("attitude", []), "constant part")}
    ylabels = {"rho_x": "rho position [1/s]", "rho_phi": "rho attitude [1/rad]",
               "bias_x": "b_hat position [m/s^2]", "bias_phi": "b_hat attitude [rad/s^2]",
               "c1_x": "c1_hat"}
    for ax, keys in zip(axes, panels):
        values, words = truth.get((keys[0],), ((), ""))
        for j, v in enumerate(values):
            ax.axhline(v, color="k", ls="--", lw=0.8, alpha=1.0 - 0.25 * (j % 3),
                       label=f"{words} ({keys[j].split('_')[1]})" if words else None)
        ax.set_ylabel(ylabels[keys[0]], fontsize=8)
    axes[-1].set_xlabel("t [s]")
    axes[0].set_title(f"Adaptive estimates against their true values {title}".strip()
                      + ("" if drew else " (no adaptive controller)"))
    for a in axes:
        a.grid(True, alpha=0.3)
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize=6, ncol=3)
    return _save(fig, path)


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt
    plt.close(fig)
    return path
