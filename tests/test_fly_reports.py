"""What `quadlink fly` reports, from one real flight of the command against the bundled
vehicle (lockstep, real UDP on 127.0.0.1), stderr a pipe as in a log: a shortened flight says
where its steady window starts (and metrics.json records it); a log gets a plain progress
line every 5 s of flight, where a terminal gets a live status line; under rate setpoints
the metrics measure the rates sent, and the law's moments, never sent, are named as its own.
A torque flight's metrics are still the moments it sent."""
from __future__ import annotations

import json
import re
import subprocess

import numpy as np
import pytest

from quadlink.companion.flightlog import read_csv
from quadlink.companion.offboard import fly

from test_fly_failures import quadlink_cmd
from test_fly_support import ENV, fly_config, vehicle_thread

def tv_and_rms(t, v, t0):
    """Total variation per second and RMS norm of a vector signal over t >= t0, computed here
    independently of quadlink.base.metrics."""
    w = t >= t0
    return (np.sum(np.abs(np.diff(v[w], axis=0))) / (t[w][-1] - t[w][0]),
            np.sqrt(np.mean(np.sum(v[w] ** 2, axis=1))))


DURATION_S = 6.0  # shorter than twice the default 10 s: the steady window is t >= 3 s


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    cwd = tmp_path_factory.mktemp("fly")
    with vehicle_thread("nominal", lockstep=True) as server:
        r = subprocess.run(quadlink_cmd() + ["fly", "--connect", f"udpout:127.0.0.1:{server.ports['api']}",
                                             "--scenario", "nominal", "--duration", f"{DURATION_S:g}",
                                             "--takeoff-alt", "1.5", "--hold", "0.5", "--log", "log"],
                           capture_output=True, text=True, env=ENV, cwd=cwd, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    metrics = json.loads((cwd / "log" / "metrics.json").read_text())
    return r, metrics, read_csv(cwd / "log" / "flight.csv")


def test_a_shortened_flight_says_and_records_where_its_steady_window_starts(flight):
    r, metrics, _ = flight
    assert "steady window: t >= 3 s of the 6 s flown (the default, t >= 10 s, needs --duration 20" in r.stderr
    assert "steady window: t >= 3 s (default 10 s" in r.stdout
    assert metrics["steady_from_s"] == 3.0


def test_stderr_that_is_not_a_terminal_gets_a_progress_line_every_5_s_of_flight(flight):
    r = flight[0]
    lines = [ln for ln in r.stderr.splitlines() if "progress: " in ln]
    tracking = [ln for ln in lines if "progress: tracking" in ln]
    assert tracking, r.stderr
    assert re.search(r"t +\d+\.\d/6 s +err +\d+\.\d+ cm", tracking[0]), tracking[0]
    assert "\r" not in r.stderr  # no status line rewritten in place in a log
    # takeoff to landing is >= 10 s of flight (6 s of track, climb, hold, land): two lines at least
    assert len(lines) >= 2, lines


def test_a_rate_flight_measures_the_rates_it_sent_not_the_laws_moments(flight):
    r, m, log = flight
    assert m["flight"]["setpoint"] == "rates"
    assert m["chattering"] is None and m["effort"] is None  # no moment was sent
    sent = np.column_stack([log["sp_0"], log["sp_1"], log["sp_2"]])
    tv, rms = tv_and_rms(log["t"], sent, 3.0)
    assert m["sent"]["rate_chatter_rad_s2"] == pytest.approx(tv, rel=1e-9)
    assert m["sent"]["rate_effort_rad_s"] == pytest.approx(rms, rel=1e-9)
    moments = np.column_stack([log["mx_nm"], log["my_nm"], log["mz_nm"]])
    law = tv_and_rms(log["t"], moments, 3.0)
    assert (m["law_chattering_nm_s"], m["law_effort_nm"]) == pytest.approx(law, rel=1e-9)
    assert "rad/s^2" in r.stdout and "the law's internal, not sent" in r.stdout, r.stdout


def test_a_torque_flight_still_measures_the_moments_it_sent(tmp_path):
    with vehicle_thread("nominal", lockstep=True) as server:
        res = fly(fly_config(server.ports["api"], tmp_path, setpoint="torque", duration_s=4.0))
    assert res.exit_code == 0, res.reason
    m, log = res.metrics, res.log
    moments = np.column_stack([log["mx_nm"], log["my_nm"], log["mz_nm"]])
    assert (m["chattering"], m["effort"]) == pytest.approx(
        tv_and_rms(log["t"], moments, 2.0), rel=1e-9)
    assert m.get("sent") is None and "law_chattering_nm_s" not in m


def test_an_attitude_flight_measures_the_attitude_it_sent(tmp_path):
    with vehicle_thread("nominal", lockstep=True) as server:
        res = fly(fly_config(server.ports["api"], tmp_path, setpoint="attitude", duration_s=4.0))
    assert res.exit_code == 0, res.reason
    m, log = res.metrics, res.log
    assert m["chattering"] is None and m["sent"]["setpoint"] == "attitude"
    # the attitude sent: the logged quaternion (FRD->NED) as ZYX Euler angles, computed here;
    # it is the law's desired attitude led by its rate (quadlink.companion.setpoints), so it
    # stays within a few hundredths of a radian of that
    w, x, y, z = (log[f"sp_{i}"] for i in range(4))
    sent = np.column_stack([np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)),
                            np.arcsin(np.clip(2 * (w * y - z * x), -1, 1)),
                            np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))])
    desired = np.column_stack([log["phi_d"], -log["theta_d"], -log["psi_d"]])
    assert np.max(np.abs(sent - desired)[log["t"] >= 2.0]) < 0.05
    tv, rms = tv_and_rms(log["t"], sent, 2.0)
    assert m["sent"]["attitude_chatter_rad_s"] == pytest.approx(tv, rel=1e-6)
    assert m["sent"]["attitude_effort_rad"] == pytest.approx(rms, rel=1e-6)
