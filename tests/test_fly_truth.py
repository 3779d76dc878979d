"""A flight on a simulator judged against the simulator's ground truth: `quadlink fly` asks
the bundled vehicle (lockstep, a child process, real UDP on 127.0.0.1) for
HIL_STATE_QUATERNION and records the truth beside the estimate (quadlink.companion.truth).

The truth comes as lat/lon in 1e-7 deg and alt in mm, so even where the estimate is the
truth the two differ by the message's rounding: at most half a unit per axis (5.56 mm
north, 5.56 cos(lat) = 3.76 mm east at the bundled home, 0.5 mm up), RMS over a moving
vehicle sqrt((11.12^2 + 7.53^2) / 12 + 1 / 12) = 3.88 mm (uniform rounding)."""
from __future__ import annotations

import argparse
import io
import math
import select
import socket
import threading
from collections import Counter

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from imperfect_vehicle import imperfect_config
from test_fly_support import fly_config, vehicle_process

from quadlink.base.frames import EARTH_RADIUS_M
from quadlink.cli.fly import report
from quadlink.companion.offboard import fly
from quadlink.companion.truth import GroundTruth
from sim_bridge.imperfections import Imperfections, Wander

HOME_LAT_DEG = 47.397742  # configs/sim.toml [home]
UNIT_M = math.radians(1e-7) * EARTH_RADIUS_M  # one 1e-7 deg of latitude [m]
HALF_UNIT_M = (0.5 * UNIT_M, 0.5 * UNIT_M * math.cos(math.radians(HOME_LAT_DEG)), 0.0005)  # x, y, z
ROUNDING_RMS_M = math.sqrt((UNIT_M ** 2 + (UNIT_M * math.cos(math.radians(HOME_LAT_DEG))) ** 2 + 1e-6) / 12.0)
WANDER = dict(wander_m=0.1, wander_tau_s=2.0, wander_seed=3)


class SpoofingRelay(threading.Thread):
    """A UDP relay between the companion and the vehicle's API link that, after the vehicle's
    first HIL_STATE_QUATERNION of each simulated second from 3 s on, sends the companion one
    spoofed or malformed HIL_STATE_QUATERNION of the next kind (real pymavlink frames from
    the relay's address: the address the companion's link is bound to). `injected` counts them."""

    KINDS = ("other_system", "other_component", "nan_quaternion", "bad_latitude", "jump",
             "backwards", "other_clock")

    def __init__(self, vehicle_port: int):
        super().__init__(daemon=True)
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind(("127.0.0.1", 0))
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.back.bind(("127.0.0.1", 0))
        self.back.connect(("127.0.0.1", vehicle_port))
        self.port = self.front.getsockname()[1]
        self.parser = mavlink2.MAVLink(None)
        self.codecs = {ids: mavlink2.MAVLink(None, srcSystem=ids[0], srcComponent=ids[1])
                       for ids in ((1, 1), (2, 1), (1, 2))}
        self.injected: Counter = Counter()
        self.peer = None
        self.second = None
        self.done = threading.Event()

    def run(self) -> None:
        while not self.done.is_set():
            ready, _, _ = select.select([self.front, self.back], [], [], 0.05)
            if self.front in ready:
                data, self.peer = self.front.recvfrom(65535)
                self.back.send(data)
            if self.back in ready:
                try:
                    data = self.back.recv(65535)
                except ConnectionRefusedError:
                    continue
                if self.peer is not None:
                    self.front.sendto(data, self.peer)
                    self._after(data)

    def _after(self, data: bytes) -> None:
        # the vehicle batches a step's frames in one datagram; MAVLink 2: 0xFD, payload
        # length, flags (1: signed), ..., message id at bytes 7-9, 12 bytes around the payload
        pos = 0
        while pos + 10 <= len(data) and data[pos] == 0xFD:
            end = pos + 12 + data[pos + 1] + (13 if data[pos + 2] & 1 else 0)
            if int.from_bytes(data[pos + 7:pos + 10], "little") == 115:
                self._spoof(self.parser.parse_buffer(data[pos:end])[0])
            pos = end

    def _spoof(self, real) -> None:
        second = real.time_usec // 1_000_000
        if second < 3 or second == self.second:
            return
        self.second = second
        kind = self.KINDS[sum(self.injected.values()) % len(self.KINDS)]
        f = dict(time_usec=real.time_usec, attitude_quaternion=list(real.attitude_quaternion),
                 rollspeed=real.rollspeed, pitchspeed=real.pitchspeed, yawspeed=real.yawspeed,
                 lat=real.lat, lon=real.lon, alt=real.alt, vx=real.vx, vy=real.vy, vz=real.vz,
                 ind_airspeed=real.ind_airspeed, true_airspeed=real.true_airspeed,
                 xacc=real.xacc, yacc=real.yacc, zacc=real.zacc)
        ids = {"other_system": (2, 1), "other_component": (1, 2)}.get(kind, (1, 1))
        if kind == "nan_quaternion":
            f["attitude_quaternion"] = [math.nan, 0.0, 0.0, 0.0]
        elif kind == "bad_latitude":
            f["lat"] = 950_000_000
        elif kind == "jump":  # 11 m north, half a millisecond later
            f.update(time_usec=real.time_usec + 500, lat=real.lat + 1000)
        elif kind == "backwards":
            f["time_usec"] = real.time_usec - 5000
        elif kind == "other_clock":
            f["time_usec"] = real.time_usec + 100_000_000
        else:  # another system or component, 3 m off
            f["lat"] = real.lat + 270
        msg = mavlink2.MAVLink_hil_state_quaternion_message(**f)
        self.front.sendto(msg.pack(self.codecs[ids]), self.peer)
        self.injected[kind] += 1

    def close(self) -> None:
        self.done.set()
        self.join(2.0)
        self.front.close()
        self.back.close()


def _fly(tmp_path, scenario: str, duration_s: float, relay: bool = False, **imperfections):
    cfg = imperfect_config(tmp_path, **imperfections)
    with vehicle_process(scenario, lockstep=True, config=cfg) as (_, port):
        spoof = SpoofingRelay(port) if relay else None
        if spoof is not None:
            spoof.start()
        try:
            fc = fly_config(spoof.port if spoof else port, tmp_path / "log", scenario=scenario,
                            duration_s=duration_s)
            res = fly(fc)
        finally:
            if spoof is not None:
                spoof.close()
    assert res.exit_code == 0, res.reason
    return res, spoof, fc


@pytest.fixture(scope="module")
def spoofed_flight(tmp_path_factory):
    """disturbed_unknown_drag (a steady error of centimetres, far above the rounding), 12 s,
    no wander, the estimator's origin 1.5 m above the take-off point (as PX4's EKF origin can
    be), through the spoofing relay."""
    return _fly(tmp_path_factory.mktemp("truth"), "disturbed_unknown_drag", 12.0, relay=True,
                origin_height_m="1.5")


def test_without_wander_the_truth_is_the_estimate(spoofed_flight):
    """The estimate is the truth: every row's truth within the message's rounding of the
    estimate (measured: at most 5.558 / 3.762 / 0.500 mm against the bounds of half a unit,
    5.560 / 3.763 / 0.500 mm), estimate_vs_truth_rms_m that rounding's RMS (measured 3.92 mm;
    bound 1.25 x the 3.89 mm of uniform rounding), and the truth's steady RMS the estimate's
    within it (|difference| <= estimate_vs_truth_rms_m by the triangle inequality; measured
    0.08 mm on 37.3 mm). The origin offset is the estimator origin's 1.5 m, exactly."""
    res, _, fc = spoofed_flight
    m, log = res.metrics, res.log
    tr = m["truth"]
    print(f"\nno wander: steady RMS {1e3 * m['steady_rms_error_m']:.3f} mm on the estimate, "
          f"{1e3 * m['truth_steady_rms_m']:.3f} mm on the truth; estimate vs truth "
          f"{1e3 * m['estimate_vs_truth_rms_m']:.3f} mm (rounding RMS {1e3 * ROUNDING_RMS_M:.3f}); "
          f"offset {m['truth_origin_offset_m']} from {tr['origin_from']}; rows {tr['rows_with_truth']}/{tr['rows']}")
    assert tr["origin_from"] == "HOME_POSITION" and tr["rows_with_truth"] == tr["rows"] == len(log["t"])
    # each row keeps its position estimate's boot-clock stamp (what `quadlink score` aligns by):
    # lockstep, so it advances with the trajectory's time, millisecond for millisecond
    tp = log["t_position_s"]
    assert np.all(np.isfinite(tp)) and np.all(np.diff(tp) >= 0)
    assert np.ptp(tp - log["t"]) <= 0.0011
    # the truth's origin, the take-off point, sits 1.5 m below the estimator's (NWU z)
    assert m["truth_origin_offset_m"] == pytest.approx([0.0, 0.0, -1.5], abs=1e-6)
    for axis, half in zip("xyz", HALF_UNIT_M):
        worst = float(np.max(np.abs(log[axis] - log[f"truth_{axis}"])))
        print(f"  {axis}: max |estimate - truth| {1e3 * worst:.3f} mm (half a unit {1e3 * half:.3f})")
        assert worst <= half + 1e-6, axis
    assert m["estimate_vs_truth_rms_m"] <= 1.25 * ROUNDING_RMS_M
    assert m["steady_rms_error_m"] > 5 * ROUNDING_RMS_M  # the comparison below means something
    assert abs(m["truth_steady_rms_m"] - m["steady_rms_error_m"]) <= m["estimate_vs_truth_rms_m"] + 1e-9
    out = io.StringIO()  # the printed table says which figure is which
    report(res, fc, argparse.Namespace(json=False, plot=False), out=out)
    text = out.getvalue()
    assert "the flight's steady RMS and max are on the autopilot's estimate; on the simulator's " \
           "ground truth (HIL_STATE_QUATERNION" in text
    assert f"steady RMS {1e3 * m['truth_steady_rms_m']:.2f} mm" in text


def test_spoofed_or_malformed_truth_is_ignored_and_counted(spoofed_flight):
    """Each spoof the relay sent during the flight (another system: the link drops it;
    another component, a NaN quaternion, a latitude of 95 deg, an 11 m jump, a stamp 5 ms
    back, one 100 s ahead of the estimate's clock) is counted under its reason exactly once,
    and none reached a row (the test above holds on the same flight)."""
    res, relay, _ = spoofed_flight
    got, inj = res.metrics["truth"]["rejected"], relay.injected
    print(f"\ninjected {dict(inj)}; rejected {got}; link {res.link}")
    assert all(inj[k] >= 2 for k in SpoofingRelay.KINDS), inj
    assert got == {"foreign": inj["other_component"], "malformed": inj["nan_quaternion"] + inj["bad_latitude"],
                   "unstamped": 0, "clock": inj["other_clock"], "backwards": inj["backwards"],
                   "jump": inj["jump"]}
    assert res.link["dropped_system"] == inj["other_system"]
    assert res.metrics["truth"]["restarts"] == 0
    assert any("not believed" in text for _, _, text in res.events)


def test_with_wander_the_truth_shows_what_the_estimate_hides(tmp_path):
    """wander_m = 0.1 (x and y), tau 2 s: row by row, estimate minus truth is the vehicle's own
    wander (sim_bridge.imperfections.Wander replayed from its seed at each row's stamp) within
    the rounding's half unit; estimate_vs_truth_rms_m is that wander's RMS over the steady
    window within the rounding's RMS (|difference| <= 3.88 mm x 1.25), and that RMS is the
    configured sqrt(2) x 0.1 m within the statistics of a 10 s window (mean square of two
    axes: relative std sqrt(5 tau / 2T) = 0.71 for T = 10 s, so only [0.3, 1.7] x holds for
    nearly every seed; seed 3 measured 0.73 x). The loop follows the estimate: its steady
    RMS on the estimate is millimetres (measured 6.1 mm), on the truth a decimetre (104.8 mm)."""
    res, _, _ = _fly(tmp_path, "nominal", 20.0, **{k: str(v) for k, v in WANDER.items()})
    m, log = res.metrics, res.log
    wander = Wander(Imperfections(**WANDER), 0.001)
    offsets = np.array([wander.offset(int(round(1000.0 * t)))[:3] for t in log["t_vehicle_s"]])
    for k, (axis, half) in enumerate(zip("xyz", HALF_UNIT_M)):
        worst = float(np.max(np.abs(log[axis] - log[f"truth_{axis}"] - offsets[:, k])))
        print(f"\n  {axis}: max |estimate - truth - wander| {1e3 * worst:.3f} mm (half a unit {1e3 * half:.3f})", end="")
        assert worst <= half + 1e-4, axis  # 1e-4: a stamp a millisecond early moves the wander < 0.1 mm
    w = log["t"] >= m["steady_from_s"]
    window_rms = float(np.sqrt(np.mean(np.sum(offsets[w] ** 2, axis=1))))
    configured = math.sqrt(2.0) * WANDER["wander_m"]
    print(f"\nwander: estimate vs truth {1e3 * m['estimate_vs_truth_rms_m']:.2f} mm, the wander's own RMS "
          f"over the window {1e3 * window_rms:.2f} mm, configured {1e3 * configured:.2f} mm; steady RMS "
          f"{1e3 * m['steady_rms_error_m']:.2f} mm on the estimate, {1e3 * m['truth_steady_rms_m']:.2f} mm "
          f"on the truth")
    assert abs(m["estimate_vs_truth_rms_m"] - window_rms) <= 1.25 * ROUNDING_RMS_M
    assert 0.3 * configured <= m["estimate_vs_truth_rms_m"] <= 1.7 * configured
    assert m["truth_steady_rms_m"] > 5.0 * m["steady_rms_error_m"]


class _Csv(list):
    append = list.append


def _hil(t_us: int, lat: int, q0: float = 1.0, ids=(1, 1)):
    codec = mavlink2.MAVLink(None, srcSystem=ids[0], srcComponent=ids[1])
    m = mavlink2.MAVLink_hil_state_quaternion_message(t_us, [q0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, lat,
                                                      85_455_940, 488_000, 0, 0, 0, 0, 0, 0, 0, 0)
    return mavlink2.MAVLink(None).parse_buffer(m.pack(codec))[0]


def test_truth_interpolates_to_the_estimates_instant_and_waits_for_it():
    """Sans-I/O: a row waits until truth stamped at or after it has come, then gets the truth
    interpolated to its instant (the middle of its millisecond) or, when a sample lies in that
    millisecond, that sample; with no truth for WAIT_S rows go out with NaN; a long run of
    rejected samples (a stray first one) restarts the track. The origin is HOME_POSITION's."""
    from quadlink.companion.messages import Target
    csv, said = _Csv(), []
    gt = GroundTruth("auto", csv, lambda text, level="info": said.append(text))
    v = Target(1, 1)
    lat0 = 473_977_420
    home = mavlink2.MAVLink_home_position_message(lat0, 85_455_940, 488_000, 0.0, 0.0, 0.0,
                                                  [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0)
    gt.feed([mavlink2.MAVLink(None).parse_buffer(home.pack(mavlink2.MAVLink(None, 1, 1)))[0]], v)
    gt.feed([_hil(1_000_000, lat0)], v)
    gt.log(("a",), 1.005, (0.0, 0.0, 0.0))  # after the newest truth: waits
    assert csv == []
    gt.feed([_hil(1_010_000, lat0 + 100)], v)  # 1.112 m north 10 ms later
    assert len(csv) == 1 and csv[0][0] == "a"
    assert csv[0][1] == pytest.approx(0.55 * 100 * UNIT_M, abs=1e-6)  # at 1.0055 s: 55 % of the way
    gt.log(("b",), 1.010, (0.0, 0.0, 0.0))  # the same millisecond as a sample: that sample
    assert csv[1][1] == pytest.approx(100 * UNIT_M, abs=1e-6)
    gt.log(("c",), 1.600, (0.0, 0.0, 0.0))  # truth silent for more than WAIT_S: no waiting
    assert len(csv) == 3 and all(math.isnan(x) for x in csv[2][1:])
    for k in range(60):  # a track far off: rejected as jumps, then a restart at the 50th
        gt.feed([_hil(1_020_000 + 10_000 * k, lat0 + 10_000_000)], v)
    assert gt.rejected["jump"] == 49 and gt.restarts == 1
    gt.close()
    assert gt.report()["origin_from"] == "HOME_POSITION" and gt.report()["origin_offset_m"] == [0.0, 0.0, 0.0]


def test_unstamped_truth_is_counted_as_such_and_points_to_the_log():
    """PX4 main (1.18 dev) streams HIL_STATE_QUATERNION with time_usec 0: no sample can be
    matched to an estimate, each is counted as `unstamped` (not `malformed`), no row gets a
    truth, and the closing notice names `quadlink score` on the autopilot's log."""
    from quadlink.companion.messages import Target
    csv, said = _Csv(), []
    gt = GroundTruth("auto", csv, lambda text, level="info": said.append(text))
    gt._ask = (_Link(), Target(1, 1), 100.0)  # as if requested (request() needs a mission)
    v = Target(1, 1)
    for k in range(5):
        gt.feed([_hil(0, 473_977_420 + k)], v)
        gt.log(("r",), 1.0 + 0.01 * k, (0.0, 0.0, 0.0))
    gt.close()
    assert gt.rejected["unstamped"] == 5 and gt.rejected["malformed"] == 0 and gt.accepted == 0
    assert len(csv) == 5 and all(math.isnan(x) for row in csv for x in row[1:])
    assert any("time_usec 0" in t and "quadlink score" in t for t in said), said


class _Link:
    def __init__(self):
        self.sent = []

    def send(self, msg):
        self.sent.append(msg)


def _mission(profile: str, serves_ql: bool):
    from types import SimpleNamespace
    from quadlink.companion.messages import Target
    return SimpleNamespace(profile=SimpleNamespace(name=profile), vehicle=Target(1, 1),
                           param=lambda name: 100.0 if serves_ql and name.startswith("QL_") else None)


def test_who_is_asked_for_the_truth_and_off_means_off(tmp_path):
    """PX4 (SIH streams its truth; a real one has none to send) and the bundled vehicle in
    either personality are asked, by SET_MESSAGE_INTERVAL 115 at the telemetry rate (capped
    at 250 Hz); a real ArduPilot, which has no such stream, is not; `--truth off` neither
    asks nor reads (its rows carry NaN) and reaches FlyConfig from the command line."""
    for profile, ql, asked in (("PX4", False, True), ("ArduPilot", True, True), ("ArduPilot", False, False)):
        link, said = _Link(), []
        GroundTruth("auto", _Csv(), lambda text, level="info": said.append(text)).request(
            link, _mission(profile, ql), 500.0)
        assert len(link.sent) == int(asked), (profile, ql)
        if asked:
            m = link.sent[0]
            assert (m.command, m.param1, m.param2) == (mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 115, 4000.0)
        else:
            assert "ArduPilot sends none" in said[0]
    csv, link = _Csv(), _Link()
    off = GroundTruth("off", csv, lambda *a: None)
    off.request(link, _mission("PX4", True), 100.0)
    off.feed([_hil(1_000_000, 473_977_420)], _mission("PX4", True).vehicle)
    off.log(("a",), 1.0, (0.0, 0.0, 0.0))
    off.close()
    assert link.sent == [] and off.accepted == 0 and math.isnan(csv[0][1]) and off.report()["source"] is None
    from test_real_autopilot_model import parse
    from quadlink.cli.fly import build_config
    assert build_config(parse("--truth", "off", "--log", str(tmp_path / "l1"))).log.truth == "off"
    assert build_config(parse("--log", str(tmp_path / "l2"))).log.truth == "auto"
