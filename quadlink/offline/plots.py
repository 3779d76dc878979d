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
               targets: dict | None = None, setpoint: str | None = None) -> list[Path]:
    """logs: label -> log dict. Writes path_3d.png, error.png, commands.png, estimates.png.
    `setpoint`: a MAVLink flight's level (rates, attitude): commands.png then shows what was
    sent, and the law's moments as its internal numbers."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return [plot_path(logs, out / "path_3d.png", title),
            plot_error(logs, out / "error.png", title),
            plot_commands(logs, out / "commands.png", title, setpoint),
            plot_estimates(logs, out / "estimates.png", title, targets)]


AXIS_COLORS = {"x": "tab:blue", "y": "tab:orange", "z": "tab:green",
               "phi": "tab:red", "theta": "tab:purple", "psi": "tab:cyan"}
LOG_STYLES = ("-", "--", "-.", ":")  # one per log when several share the axes


def _errors_mm(log) -> tuple:
    """Per-axis position error p - p_ref [mm]."""
    return tuple(1e3 * (np.asarray(log[a]) - np.asarray(log[a + "_ref"])) for a in ("x", "y", "z"))


def plot_path(logs, path, title=""):
    """The path in 3D with the reference drawn over it, and beside it the error along the
    path: at the scale of a metre-sized helix a millimetre is invisible in 3D."""
    plt = _plt()
    fig = plt.figure(figsize=(13, 5.5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ax.computed_zorder = False  # draw order decides: the reference lies on top of the flights
    first = next(iter(logs.values()))
    for label, log in logs.items():
        ax.plot(log["x"], log["y"], log["z"], lw=1.2, label=label)
    ax.plot(first["x_ref"], first["y_ref"], first["z_ref"], color="k", ls=(0, (4, 3)), lw=1.0,
            label="reference (on top)")
    ax.set_xlabel("x north [m]")
    ax.set_ylabel("y west [m]")
    ax.set_zlabel("z up [m]")
    ax.set_title(_title(f"Path against reference {title}"), fontsize=10)
    ax.legend(loc="upper left", fontsize=8)
    ax2 = fig.add_subplot(1, 2, 2)
    for label, log in logs.items():
        ref = np.column_stack([log["x_ref"], log["y_ref"], log["z_ref"]])
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(ref, axis=0), axis=1))])
        ax2.semilogy(s, np.maximum(1e3 * np.asarray(log["err_m"]), 1e-3), lw=1.0, label=label)
    ax2.set_xlabel("distance along the reference [m]")
    ax2.set_ylabel("position error |p - p_ref| [mm] (log)")
    ax2.set_title("Error along the path", fontsize=10)
    ax2.grid(True, which="both", alpha=0.3)
    ax2.legend(fontsize=8)
    return _save(fig, path)


def plot_error(logs, path, title=""):
    """The error norm (linear and log) and each axis's error, in mm."""
    plt = _plt()
    fig, axes = plt.subplots(5, 1, figsize=(9, 11), sharex=True)
    for label, log in logs.items():
        e_mm = 1e3 * np.asarray(log["err_m"])
        axes[0].plot(log["t"], e_mm, lw=1.0, label=label)
        axes[1].semilogy(log["t"], np.maximum(e_mm, 1e-3), lw=1.0, label=label)
        for a, e in zip(axes[2:], _errors_mm(log)):
            a.plot(log["t"], e, lw=1.0, label=label)
    for a, ylabel in zip(axes, ("|p - p_ref| [mm]", "|p - p_ref| [mm] (log)", "x - x_ref [mm]",
                                "y - y_ref [mm]", "z - z_ref [mm]")):
        a.set_ylabel(ylabel, fontsize=8)
        a.grid(True, alpha=0.3)
    # The linear panels are scaled to the flight after its first third (at most 10 s, where
    # the steady window starts): the take-off's metre would squash millimetres to a line.
    t_end = max(float(log["t"][-1]) for log in logs.values() if len(log["t"]))
    t_from = min(10.0, t_end / 3.0)
    for k, a in enumerate(axes):
        if k == 1:
            continue
        series = [1e3 * np.asarray(log["err_m"]) if k == 0 else _errors_mm(log)[k - 2]
                  for log in logs.values()]
        late = np.concatenate([y[np.asarray(log["t"]) >= t_from] for y, log in zip(series, logs.values())])
        late = late[np.isfinite(late)]
        if late.size:
            lo, hi = float(late.min()), float(late.max())
            pad = 0.1 * (hi - lo) + 1e-3
            a.set_ylim(lo - pad, hi + pad)
            a.axvspan(0.0, t_from, color="0.92", zorder=0)
    axes[2].text(0.005, 0.04, f"t < {t_from:.3g} s shaded: off the scale where it is larger",
                 transform=axes[2].transAxes, fontsize=7, color="0.3")
    axes[-1].set_xlabel("t [s]")
    axes[0].legend(fontsize=8)
    axes[0].set_title(_title(f"Tracking error, norm and per axis {title}"))
    return _save(fig, path)


SENT_PANELS = {  # setpoint level -> (log column or source, label) of what was sent
    "rates": (("sp_0", "roll rate p sent [rad/s] (FRD)"), ("sp_1", "pitch rate q sent [rad/s] (FRD)"),
              ("sp_2", "yaw rate r sent [rad/s] (FRD)")),
    "attitude": (("att_0", "roll sent [rad] (NED)"), ("att_1", "pitch sent [rad] (NED)"),
                 ("att_2", "yaw sent [rad] (NED)")),
}


def _sent(log, key):
    if not key.startswith("att_"):
        return log[key]
    from quadlink.base.frames import quat_to_euler
    quats = zip(log["sp_0"], log["sp_1"], log["sp_2"], log["sp_3"])
    euler = np.array([quat_to_euler(q) for q in quats]).reshape(-1, 3)
    return euler[:, int(key[-1])]


def plot_commands(logs, path, title="", setpoint=None):
    """Thrust and the three body moments; for a flight that sent rates or attitude, the
    setpoints sent instead, and the law's moments in one panel as what they are there: its
    internal numbers, never applied."""
    plt = _plt()
    sent = SENT_PANELS.get(setpoint)
    flown = {k: v for k, v in logs.items() if "sp_0" in v} if sent else {}
    if not flown:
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
        axes[0].set_title(_title(f"Thrust and moments {title}"))
        axes[-1].set_xlabel("t [s]")
        return _save(fig, path)
    fig, axes = plt.subplots(5, 1, figsize=(9, 11), sharex=True)
    for i, (label, log) in enumerate(flown.items()):
        axes[0].plot(log["t"], log["sp_thrust"], lw=0.8, label=label)
        for a, (key, _) in zip(axes[1:4], sent):
            a.plot(log["t"], _sent(log, key), lw=0.8, label=label)
        for key, axis, word in (("mx_nm", "phi", "roll"), ("my_nm", "theta", "pitch"), ("mz_nm", "psi", "yaw")):
            axes[4].plot(log["t"], log[key], color=AXIS_COLORS[axis], ls=LOG_STYLES[i % 4], lw=0.8,
                         label=word if len(flown) == 1 else f"{label} {word}")
    labels = ("thrust T sent [0-1]", *(lab for _, lab in sent), "law's internal moment\n(not sent) [N m]")
    for a, ylabel in zip(axes, labels):
        a.set_ylabel(ylabel, fontsize=8)
        a.grid(True, alpha=0.3)
        _min_span(a, 0.01)
    axes[0].legend(fontsize=8)
    axes[4].legend(fontsize=7, ncol=3)
    axes[0].set_title(_title(f"Setpoints sent ({setpoint}) and the law's internal moments {title}"))
    axes[-1].set_xlabel("t [s]")
    return _save(fig, path)


def plot_targets(*metrics: dict | None) -> dict | None:
    """The reference lines of the estimates figure from flights' metrics: the drag targets,
    where the scenario knows it the bias truth (its disturbance's constant part and kf w / m
    of a steady wind), and the estimates' projection bounds (the first flight that has them)."""
    if not metrics or not metrics[0]:
        return None
    m0 = metrics[0]
    out = dict(m0.get("true_drag_over_inertia") or {})
    if m0.get("true_bias"):
        out["bias"] = m0["true_bias"]
    bounds = {}
    for m in metrics:  # controllers bound different estimates: the first to bound one says
        for k, b in ((m or {}).get("estimate_bounds") or {}).items():
            bounds.setdefault(k, b)
    if bounds:
        out["bounds"] = bounds
    return out or None


ESTIMATE_PANELS = (("rho_x", "rho_y", "rho_z"), ("rho_phi", "rho_theta", "rho_psi"),
                   ("bias_x", "bias_y", "bias_z"), ("bias_phi", "bias_theta", "bias_psi"),
                   ("c1_x", "c1_y", "c1_z"), ("c1_phi", "c1_theta", "c1_psi"))
AXES6 = ("x", "y", "z", "phi", "theta", "psi")


def plot_estimates(logs, path, title="", targets=None):
    """Adaptive estimates against their true values (dotted, the axis's colour) and their
    projection bounds (grey dashed): one colour per axis, one line style per log. An estimate
    that ends on its bound says so in the legend. The bias panels appear when a log has bias
    estimates (absmc-bias)."""
    from quadlink.base.metrics import at_bound
    plt = _plt()

    def has_key(log, key):
        return key in log and bool(np.any(np.isfinite(log[key])))

    def has(key):
        return any(has_key(log, key) for log in logs.values())

    panels = [keys for keys in ESTIMATE_PANELS if not keys[0].startswith("bias_") or has(keys[0])]
    fig, axes = plt.subplots(len(panels), 1, figsize=(9, 2.4 * len(panels)), sharex=True)
    targets = targets or {}
    bounds = targets.get("bounds") or {}
    drew = False
    adaptive = {k: v for k, v in logs.items() if any(has_key(v, key) for keys in panels for key in keys)}
    for i, (label, log) in enumerate(adaptive.items()):
        for ax, keys in zip(axes, panels):
            for key in keys:
                y = log.get(key)
                if y is None or not np.any(np.isfinite(y)):
                    continue
                drew = True
                kind, axis = key.split("_")
                b = bounds.get("c1_hat" if kind == "c1" else kind)
                end = " (at its bound)" if b and at_bound(float(y[-1]), b[AXES6.index(axis)]) else ""
                ax.plot(log["t"], y, color=AXIS_COLORS[axis], ls=LOG_STYLES[i % 4], lw=1.0,
                        label=(axis if len(adaptive) == 1 else f"{label} {axis}") + end)
    truth = {"rho_x": (targets.get("position", []), "true kf/m"),
             "rho_phi": (targets.get("attitude", []), "true ka/I"),
             "bias_x": ((targets.get("bias") or {}).get("position", []), "true constant part + kf w/m"),
             "bias_phi": ((targets.get("bias") or {}).get("attitude", []), "true constant part")}
    ylabels = {"rho_x": "rho position [1/s]", "rho_phi": "rho attitude [1/rad]",
               "bias_x": "b_hat position [m/s^2]", "bias_phi": "b_hat attitude [rad/s^2]",
               "c1_x": "c1_hat position [m/s^2]", "c1_phi": "c1_hat attitude [rad/s^2]"}
    for ax, keys in zip(axes, panels):
        values, words = truth.get(keys[0], ((), ""))
        if len(values) and max(values) - min(values) <= 1e-12 * max(1.0, abs(values[0])):
            # one truth for every axis: one black line, not three on top of each other
            ax.axhline(values[0], color="k", ls=":", lw=1.3, label=f"{words} (all axes)")
            values = ()
        for key, v in zip(keys, values):
            ax.axhline(v, color=AXIS_COLORS[key.split("_")[1]], ls=":", lw=1.3,
                       label=f"{words} ({key.split('_')[1]})")
        _draw_bounds(ax, keys, bounds)
        ax.set_ylabel(ylabels[keys[0]], fontsize=8)
    axes[-1].set_xlabel("t [s]")
    axes[0].set_title(_title(f"Adaptive estimates against their true values {title}"
                             + ("" if drew else " (no adaptive controller)")))
    for a in axes:
        a.grid(True, alpha=0.3)
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize=6, ncol=4, loc="best")
    return _save(fig, path)


def _draw_bounds(ax, keys, bounds) -> None:
    """Dashed lines at a panel's projection bounds, each value once (rho: the same bounds on
    the three axes of a layer; c1_hat and b_hat: one per axis), in the data's range only when
    it comes near: a bound far off would squash the estimates flat."""
    kind = keys[0].split("_")[0]
    b = bounds.get("c1_hat" if kind == "c1" else kind)
    if not b:
        return
    values = sorted({v for key in keys for v in b[AXES6.index(key.split("_")[1])]})
    lo, hi = ax.get_ylim()
    span = max(hi - lo, 1e-12)
    shown = [v for v in values if lo - 0.5 * span <= v <= hi + 0.5 * span]
    for j, v in enumerate(shown):
        ax.axhline(v, color="0.45", ls="--", lw=0.9, label="projection bound" if j == 0 else None)


def _min_span(ax, span: float) -> None:
    """A flat signal (a constant yaw) drawn on a readable scale, not as 1e-16 offsets."""
    lo, hi = ax.get_ylim()
    if hi - lo < span:
        mid = 0.5 * (lo + hi)
        ax.set_ylim(mid - 0.5 * span, mid + 0.5 * span)
    ax.ticklabel_format(axis="y", useOffset=False)


def _title(text: str) -> str:
    """A figure title on at most two lines (a flight's title names its setpoints and rate)."""
    import textwrap
    return "\n".join(textwrap.wrap(text, 75)[:2])


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt
    plt.close(fig)
    return path
