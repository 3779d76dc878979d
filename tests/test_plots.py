"""The figures say what they show: the error along the path beside the 3D path (at a metre's
scale a millimetre is invisible), the error per axis, one colour per estimate axis with the
projection bounds marked (and the table's '*' where an estimate sits on one), and, for a
flight that sent rate setpoints, the rates it sent with the law's moments labelled as its
internal numbers. Each figure is drawn from a real offline flight and inspected as a
matplotlib figure before it is saved."""
from __future__ import annotations

import numpy as np
import pytest

from quadlink.offline import plots
from quadlink.offline.report import table
from quadlink.offline.scenarios import load_scenario
from quadlink.offline.simulate import simulate


@pytest.fixture(scope="module")
def disturbed():
    """absmc-ext on `disturbed`: its x drag estimate ends on its bound (README: [1 0 0])."""
    return simulate("absmc-ext", load_scenario("disturbed"))


@pytest.fixture
def figures(monkeypatch, tmp_path):
    """Figures are kept for inspection instead of being closed."""
    drawn = []

    def keep(fig, path):
        drawn.append(fig)
        return tmp_path / path.name

    monkeypatch.setattr(plots, "_save", keep)
    yield drawn
    import matplotlib.pyplot as plt
    for fig in drawn:
        plt.close(fig)


def test_the_path_figure_has_the_error_along_the_path_beside_it(disturbed, figures):
    log = disturbed.log
    plots.plot_path({"absmc-ext": log}, plots.Path("path_3d.png"))
    fig = figures[-1]
    assert len(fig.axes) == 2
    ax3d, along = fig.axes
    assert ax3d.get_lines()[-1].get_label().startswith("reference")  # drawn last: on top
    assert along.get_xlabel() == "distance along the reference [m]" and "[mm]" in along.get_ylabel()
    line = along.get_lines()[0]
    assert np.allclose(line.get_ydata(), np.maximum(1e3 * log["err_m"], 1e-3))
    s = line.get_xdata()
    assert s[0] == 0.0 and np.all(np.diff(s) >= 0) and s[-1] > 10.0  # the 30 s helix is ~15 m long


def test_the_error_figure_shows_each_axis_in_mm(disturbed, figures):
    log = disturbed.log
    plots.plot_error({"absmc-ext": log}, plots.Path("error.png"))
    axes = figures[-1].axes
    assert [a.get_ylabel() for a in axes[2:]] == ["x - x_ref [mm]", "y - y_ref [mm]", "z - z_ref [mm]"]
    for a, k in zip(axes[2:], "xyz"):
        assert np.allclose(a.get_lines()[0].get_ydata(), 1e3 * (log[k] - log[k + "_ref"]))
        lo, hi = a.get_ylim()  # scaled to the steady part, not the take-off's metre
        assert hi - lo < 500.0, (k, lo, hi)


def test_estimates_have_one_colour_per_axis_and_their_bounds_marked(disturbed, figures):
    m = disturbed.metrics
    assert m["estimate_bounds"]["rho"][0] == [0.0, 1.0]
    assert m["estimates"]["rho"][0] == 1.0  # the bound, not a learnt value
    plots.plot_estimates({"absmc-ext": disturbed.log}, plots.Path("estimates.png"),
                         targets=plots.plot_targets(m))
    rho_pos = figures[-1].axes[0]
    lines = rho_pos.get_lines()
    estimates = [ln for ln in lines if ln.get_label()[:1] in "xyz"]
    assert len({ln.get_color() for ln in estimates}) == 3
    assert any(ln.get_label() == "x (at its bound)" for ln in estimates)
    bounds = [ln for ln in lines if ln.get_linestyle() == "--"]
    assert any(np.allclose(ln.get_ydata(), 1.0) for ln in bounds)
    assert "projection bound" in [ln.get_label() for ln in bounds]


def test_the_table_marks_an_estimate_on_its_bound_and_says_what_the_mark_means(disturbed):
    text = table([disturbed.metrics])
    assert "[1* " in text
    assert "* the estimate sits on its projection bound (rho_pos in [0, 1] 1/s)" in text


def test_a_rate_flights_commands_figure_shows_the_rates_sent_and_labels_the_moments(disturbed, figures):
    log = dict(disturbed.log)
    # a flight log's setpoint columns, as the companion writes them (FRD rates, thrust T)
    log.update(sp_0=log["p_d"], sp_1=-log["q_d"], sp_2=-log["r_d"], sp_3=0.0 * log["t"],
               sp_thrust=log["thrust_n"] / 20.0)
    plots.plot_commands({"absmc-ext": log}, plots.Path("commands.png"), setpoint="rates")
    axes = figures[-1].axes
    labels = [a.get_ylabel() for a in axes]
    assert labels[1:4] == ["roll rate p sent [rad/s] (FRD)", "pitch rate q sent [rad/s] (FRD)",
                           "yaw rate r sent [rad/s] (FRD)"]
    assert labels[4] == "law's internal moment\n(not sent) [N m]"
    assert np.allclose(axes[1].get_lines()[0].get_ydata(), log["sp_0"])
    plots.plot_commands({"absmc-ext": disturbed.log}, plots.Path("commands.png"))  # offline: as before
    assert [a.get_ylabel() for a in figures[-1].axes][1] == "u2 roll moment [N m]"
