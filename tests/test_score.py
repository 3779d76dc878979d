"""`quadlink score`: a flight scored against the truth in the autopilot's own log. The logs are
synthetic (tests/ulog_writer.py, tests/dataflash_writer.py) and read by the real readers
(pyulog, pymavlink's DFReader), with a known truth, origin offset and clock shift:

- the vehicle flies a circle of radius 1 m at 1 m/s around (0, 0, 2) in the estimate's frame;
  the truth is the reference plus a known error (10 mm along x and 4 mm in z, steady), the
  estimate the truth plus a known error (a 20 mm y bias, a 5 mm x sine, a -30 mm z bias);
- the flight starts T0_BOOT_S into the autopilot's boot clock, its rows stamped in whole
  milliseconds as LOCAL_POSITION_NED's time_boot_ms is;
- the truth's origin sits OFFSET_NWU_M from the estimate's (both in the log as lat/lon/alt)."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from dataflash_writer import DataflashWriter
from ulog_writer import ULogWriter

from quadlink.base import frames
from quadlink.cli.main import main
from quadlink.companion.flightlog import FIELDS, FlightCsv, write_json
from quadlink.truth.align import score
from quadlink.truth.read import read_truth

T0_BOOT_S = 41.2373            # the trajectory's t = 0 on the autopilot's boot clock
OFFSET_NWU_M = (0.75, -1.25, -1.5)   # where the truth's origin sits in the estimate's frame
EST_ORIGIN = (47.397742, 8.545594, 488.0)
RATE_HZ = 100.0                # flight rows
DURATION_S = 20.0
STEADY_S = 10.0
TRUTH_ERR_X_M = 0.010          # truth - reference, everywhere: along x ...
TRUTH_ERR_Z_M = 0.004          # ... and z
EST_BIAS_Y_M = 0.020           # estimate - truth
EST_SINE_X_M = 0.005
EST_BIAS_Z_M = -0.030


def reference(t):
    t = np.asarray(t, dtype=float)
    return np.column_stack([np.cos(t), np.sin(t), np.full_like(t, 2.0)])


def truth_nwu(t):
    """The truth in the estimate's frame (NWU) at trajectory time t."""
    return reference(t) + np.array([TRUTH_ERR_X_M, 0.0, TRUTH_ERR_Z_M])


def estimate_error(t):
    t = np.asarray(t, dtype=float)
    return np.column_stack([EST_SINE_X_M * np.sin(3.0 * t), np.full_like(t, EST_BIAS_Y_M),
                            np.full_like(t, EST_BIAS_Z_M)])


def truth_origin():
    """The truth's origin as lat/lon/alt: OFFSET_NWU_M from the estimate's origin."""
    n, e, d = frames.nwu_to_ned(OFFSET_NWU_M)
    lat, lon = frames.local_to_global(n, e, EST_ORIGIN[0], EST_ORIGIN[1])
    return lat, lon, EST_ORIGIN[2] - d


def truth_in_own_frame_ned(t):
    """What the simulator logs: NED from its own origin."""
    return (truth_nwu(t) - np.array(OFFSET_NWU_M)) * np.array([1.0, -1.0, -1.0])


def write_flight(d, *, shift_s=0.0, exact=False, with_live=False, drop_position_stamp=False):
    """A flight directory as `quadlink fly` leaves it (flight.csv, metrics.json)."""
    t = np.arange(0.0, DURATION_S, 1.0 / RATE_HZ)
    boot = np.floor((T0_BOOT_S + t) * 1000.0) / 1000.0   # whole milliseconds
    inst = boot + 0.0005 - T0_BOOT_S   # the instant a millisecond stamp stands for, trajectory time
    tru = truth_nwu(inst)
    est = tru + (0.0 if exact else estimate_error(inst))
    ref = reference(inst)
    log = FlightCsv(d / "flight.csv")
    col = {f: i for i, f in enumerate(FIELDS)}
    for k in range(len(t)):
        row = [math.nan] * len(FIELDS)
        row[col["t"]] = inst[k]
        for j, a in enumerate("xyz"):
            row[col[a]], row[col[f"{a}_ref"]] = est[k, j], ref[k, j]
            row[col[f"truth_{a}"]] = tru[k, j] if with_live else math.nan
        row[col["err_m"]] = float(np.linalg.norm(est[k] - ref[k]))
        row[col["t_vehicle_s"]] = boot[k] + shift_s   # shift_s: stamps wrong by that much
        row[col["t_position_s"]] = math.nan if drop_position_stamp else boot[k] + shift_s
        log.append(tuple(row))
    log.close()
    e = np.linalg.norm(est - ref, axis=1)[t >= STEADY_S]
    write_json(d / "metrics.json", {"controller": "absmc-ext", "scenario": "nominal", "steady_from_s": STEADY_S,
                                    "steady_rms_error_m": float(np.sqrt(np.mean(e ** 2)))})
    return d


def expected(t_from=STEADY_S, axes=3):
    """The truth's steady RMS and the estimate's RMS against it, 3-D or (axes=2) horizontal."""
    t = np.arange(t_from, DURATION_S, 0.001)
    ee = estimate_error(t)[:, :axes]
    truth_err = np.array([TRUTH_ERR_X_M, 0.0, TRUTH_ERR_Z_M])[:axes]
    return float(np.linalg.norm(truth_err)), float(np.sqrt(np.mean(np.sum(ee ** 2, axis=1))))


ULOG_TOPICS = {
    "vehicle_local_position_groundtruth": [("uint64_t", "timestamp"), ("uint64_t", "timestamp_sample"),
                                           ("float", "x"), ("float", "y"), ("float", "z"),
                                           ("double", "ref_lat"), ("double", "ref_lon"), ("float", "ref_alt"),
                                           ("bool", "xy_global")],
    "vehicle_local_position": [("uint64_t", "timestamp"), ("float", "x"), ("float", "y"), ("float", "z"),
                               ("double", "ref_lat"), ("double", "ref_lon"), ("float", "ref_alt"),
                               ("bool", "xy_global")],
}


def write_ulog(path, *, truth=True, rate_hz=50.0, boot_from_s=T0_BOOT_S - 1.0):
    """PX4's log: the truth at 50 Hz (its logger's rate for the topic) from boot_from_s to a
    second after the flight (or 5 s after boot_from_s); the estimate's topic (only its reference matters here) at 10 Hz."""
    topics = dict(ULOG_TOPICS) if truth else {"vehicle_local_position": ULOG_TOPICS["vehicle_local_position"]}
    w = ULogWriter(path, topics, info={"sys_name": "PX4", "ver_sw_release_str": "v1.18.0-dev"})
    to = truth_origin()
    step_us = int(1e6 / rate_hz)
    end_s = max(T0_BOOT_S + DURATION_S + 1.0, boot_from_s + 5.0)
    stamps = np.arange(int(boot_from_s * 1e6) // step_us * step_us, int(end_s * 1e6), step_us)
    pos = truth_in_own_frame_ned(stamps * 1e-6 - T0_BOOT_S)
    for us, p in zip(stamps.tolist(), pos.tolist()):
        if us % 100_000 == 0:
            w.data("vehicle_local_position", timestamp=us + 7, x=0.0, y=0.0, z=0.0, ref_lat=EST_ORIGIN[0],
                   ref_lon=EST_ORIGIN[1], ref_alt=EST_ORIGIN[2], xy_global=True)
        if truth:
            w.data("vehicle_local_position_groundtruth", timestamp=us + 150, timestamp_sample=us,
                   x=p[0], y=p[1], z=p[2], ref_lat=to[0], ref_lon=to[1], ref_alt=to[2], xy_global=True)
    w.close()
    return path


DF_MESSAGES = {"SIM2": ("QdddfffffI", "TimeUS,PN,PE,PD,VN,VE,VD,As,ASpdU,UFC"),
               "SIM": ("QccCfLLffff", "TimeUS,Roll,Pitch,Yaw,Alt,Lat,Lng,Q1,Q2,Q3,Q4"),
               "ORGN": ("QBLLe", "TimeUS,Type,Lat,Lng,Alt"),
               "MSG": ("QZ", "TimeUS,Message")}


DF_STEP_US = 10_000  # SIM2 and SIM at 100 Hz (SITL logs them at its loop rate; fewer here keeps DFReader quick)


def write_bin(path, *, truth=True):
    """ArduPilot SITL's log: SIM2 (position from the simulator's home) and SIM (its lat/lon/alt)
    from a second before the flight to a second after, the EKF origin (ORGN type 0) once; the
    truth's origin here is that home."""
    w = DataflashWriter(path, DF_MESSAGES)
    w.write("MSG", TimeUS=1000, Message="ArduCopter V4.7.0-dev (test)")
    home = truth_origin()
    w.write("ORGN", TimeUS=2000, Type=0, Lat=EST_ORIGIN[0], Lng=EST_ORIGIN[1], Alt=EST_ORIGIN[2])
    w.write("ORGN", TimeUS=2000, Type=1, Lat=home[0], Lng=home[1], Alt=home[2])
    stamps = np.arange(int((T0_BOOT_S - 1.0) * 1e6) // DF_STEP_US * DF_STEP_US,
                       int((T0_BOOT_S + DURATION_S + 1.0) * 1e6), DF_STEP_US)
    pos = truth_in_own_frame_ned(stamps * 1e-6 - T0_BOOT_S)
    for us, (n, e, d) in zip(stamps.tolist() if truth else [], pos.tolist()):
        w.write("SIM2", TimeUS=us, PN=n, PE=e, PD=d, VN=0.0, VE=0.0, VD=0.0, As=0.0, ASpdU=1.0, UFC=0)
        lat, lon = frames.local_to_global(n, e, home[0], home[1])
        w.write("SIM", truncate=True, TimeUS=us, Roll=0.0, Pitch=0.0, Yaw=0.0, Alt=home[2] - d, Lat=lat, Lng=lon,
                Q1=1.0, Q2=0.0, Q3=0.0, Q4=0.0)
    w.close()
    return path


@pytest.fixture(scope="module")
def ulg(tmp_path_factory):
    return write_ulog(tmp_path_factory.mktemp("px4") / "log.ulg")


@pytest.fixture(scope="module")
def binlog(tmp_path_factory):
    return write_bin(tmp_path_factory.mktemp("ap") / "00000001.BIN")


@pytest.mark.parametrize("kind", ["ulg", "bin"])
def test_score_recovers_the_known_truth_offset_and_clock(kind, ulg, binlog, tmp_path, request):
    """The truth's steady RMS is the known 10 mm, estimate-vs-truth the known error's RMS, the
    offset the known one (ULog: to 1e-5 m, float32 positions; dataflash: 2 mm, SIM's lat/lon
    in 1e-7 deg cut toward zero, as ArduPilot logs them: uncorrected, the home is 4-6 mm off) and the trajectory's t = 0 the known boot instant (within 0.5 ms)."""
    log_path = ulg if kind == "ulg" else binlog
    flight = write_flight(tmp_path, with_live=True)
    assert main(["score", str(flight), "--truth", str(log_path)]) == 0
    out = json.loads((flight / "score.json").read_text())
    truth_rms, est_rms = expected()
    tl = out["truth_log"]
    print(f"\n{kind}: truth RMS {out['truth_steady_rms_m']:.6f} (known {truth_rms}), estimate vs truth "
          f"{out['estimate_vs_truth_rms_m']:.6f} ({est_rms:.6f}), offset {tl['origin_offset_m']}, "
          f"t0 {tl['trajectory_t0_boot_s']:.5f}, log vs stream {tl['log_vs_stream_rms_m']:.2e}")
    tol = 1e-5 if kind == "ulg" else 2e-3
    # the truth between samples is linear: a chord of the 1 m circle, at most v^2 dt^2 / 8R off
    # (50 um at the ULog's 50 Hz, 12.5 um at the dataflash's 100 Hz)
    interp = (1.0 * (0.02 if kind == "ulg" else DF_STEP_US * 1e-6)) ** 2 / 8.0
    assert tl["origin_offset_m"] == pytest.approx(OFFSET_NWU_M, abs=tol)
    assert tl["offset_from"] == "origins in the log"
    assert tl["trajectory_t0_boot_s"] == pytest.approx(T0_BOOT_S, abs=5e-4)
    assert tl["rows_with_truth"] == tl["rows"] == int(DURATION_S * RATE_HZ)
    assert out["truth_steady_rms_m"] == pytest.approx(truth_rms, abs=tol + interp)
    assert out["estimate_vs_truth_rms_m"] == pytest.approx(est_rms, abs=tol + interp)
    assert out["estimate_vs_truth_mean_m"][1] == pytest.approx(EST_BIAS_Y_M, abs=tol + interp)
    # horizontal alone: without the truth's 4 mm and the estimate's 30 mm in z
    truth_xy, est_xy = expected(axes=2)
    assert out["truth_steady_rms_xy_m"] == pytest.approx(truth_xy, abs=tol + interp)
    assert out["estimate_vs_truth_rms_xy_m"] == pytest.approx(est_xy, abs=tol + interp)
    assert tl["log_vs_stream_rms_m"] < tol + interp
    assert out["steady_rms_error_m"] is not None and out["controller"] == "absmc-ext"
    assert tl["autopilot"].startswith("PX4" if kind == "ulg" else "ArduCopter")


def test_alignment_is_exact_to_the_sample(ulg, tmp_path):
    """An estimate that is the truth scores within the interpolation's 50 um of it; the same
    flight with its boot stamps one truth sample (20 ms at 1 m/s: 20 mm) late does not (so an
    alignment off by a sample fails the first assertion)."""
    track = read_truth(ulg)
    from quadlink.companion.flightlog import read_csv
    on = score(read_csv(write_flight(tmp_path / "on", exact=True) / "flight.csv"), track, STEADY_S)
    late = score(read_csv(write_flight(tmp_path / "late", exact=True, shift_s=0.020) / "flight.csv"),
                 track, STEADY_S)
    print(f"\nexact estimate: {1e3 * on['estimate_vs_truth_rms_m']:.4f} mm; a sample late: "
          f"{1e3 * late['estimate_vs_truth_rms_m']:.2f} mm")
    assert on["estimate_vs_truth_rms_m"] < 5e-5
    assert late["estimate_vs_truth_rms_m"] > 0.015


def test_without_origins_the_mean_difference_is_removed_and_said(tmp_path):
    """A ULog whose topics carry no reference: the offset is the flight's mean difference, and
    the score says that a constant estimate bias (here the 20 mm in y) goes with it."""
    topics = {"vehicle_local_position_groundtruth": [("uint64_t", "timestamp"), ("float", "x"),
                                                     ("float", "y"), ("float", "z")]}
    w = ULogWriter(tmp_path / "bare.ulg", topics)
    stamps = np.arange(int(T0_BOOT_S - 1) * 1_000_000, int((T0_BOOT_S + DURATION_S + 1) * 1e6), 20_000)
    for us, p in zip(stamps.tolist(), truth_in_own_frame_ned(stamps * 1e-6 - T0_BOOT_S).tolist()):
        w.data("vehicle_local_position_groundtruth", timestamp=us, x=p[0], y=p[1], z=p[2])
    w.close()
    flight = write_flight(tmp_path / "f")
    from quadlink.companion.flightlog import read_csv
    out = score(read_csv(flight / "flight.csv"), read_truth(tmp_path / "bare.ulg"), STEADY_S)
    tl = out["truth_log"]
    assert tl["offset_from"].startswith("mean difference")
    assert any("constant estimate bias" in n for n in tl["notes"])
    assert tl["origin_offset_m"][1] == pytest.approx(OFFSET_NWU_M[1] + EST_BIAS_Y_M, abs=1e-4)
    assert abs(out["estimate_vs_truth_mean_m"][1]) < 1e-3


def test_an_old_flight_log_is_aligned_by_its_attitude_stamp_and_says_so(ulg, tmp_path):
    flight = write_flight(tmp_path, drop_position_stamp=True)
    from quadlink.companion.flightlog import read_csv
    out = score(read_csv(flight / "flight.csv"), read_truth(ulg), STEADY_S)
    assert out["truth_log"]["stamp_column"] == "t_vehicle_s"
    assert any("attitude's stamp" in n for n in out["truth_log"]["notes"])


def _fails(capsys, argv, *needles):
    assert main(argv) == 2
    err = capsys.readouterr().err
    for n in needles:
        assert n in err, err
    return err


def test_bad_input_exits_2_naming_the_problem_and_the_fix(tmp_path, capsys, ulg):
    flight = write_flight(tmp_path / "f")
    _fails(capsys, ["score", str(flight), "--truth", str(tmp_path / "none.ulg")], "no such file", "rootfs/log")
    junk = tmp_path / "flight.tlog"
    junk.write_bytes(b"\x00\x05\xfd" + bytes(100))
    _fails(capsys, ["score", str(flight), "--truth", str(junk)], "neither a PX4 ULog", "give the log")
    cut = tmp_path / "cut.ulg"
    cut.write_bytes(ulg.read_bytes()[:12])
    _fails(capsys, ["score", str(flight), "--truth", str(cut)], "not a readable ULog")
    no_truth = write_ulog(tmp_path / "estimate_only.ulg", truth=False)
    _fails(capsys, ["score", str(flight), "--truth", str(no_truth)],
           "no vehicle_local_position_groundtruth", "simulator")
    no_sim2 = write_bin(tmp_path / "nosim.BIN", truth=False)
    _fails(capsys, ["score", str(flight), "--truth", str(no_sim2)], "no SIM2", "SITL")
    later = write_ulog(tmp_path / "later.ulg", boot_from_s=T0_BOOT_S + DURATION_S + 1.0)
    _fails(capsys, ["score", str(flight), "--truth", str(later)], "no time overlap", "during this flight")
    _fails(capsys, ["score", str(tmp_path / "nowhere"), "--truth", str(ulg)], "no flight.csv", "quadlink fly")
