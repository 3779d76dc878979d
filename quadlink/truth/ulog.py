"""PX4's ULog (.ulg) as a truth track, read with pyulog.

SIH (and PX4's other simulators) log the true state as vehicle_local_position_groundtruth:
x/y/z NED [m] from its own reference (ref_lat/ref_lon/ref_alt: SIH's SIH_LOC_LAT0/LON0/H0),
stamped on PX4's boot clock (hrt, the clock of LOCAL_POSITION_NED's time_boot_ms). The
estimate's origin is vehicle_local_position's reference (the EKF's origin, set at its first
GNSS fix), logged in the same file."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from quadlink.truth.track import TruthLogError, TruthTrack

MAGIC = b"ULog\x01\x12\x35"
TRUTH_TOPIC = "vehicle_local_position_groundtruth"
ESTIMATE_TOPIC = "vehicle_local_position"


def is_ulog(head: bytes) -> bool:
    return head.startswith(MAGIC)


def read_ulog(path: Path | str) -> TruthTrack:
    from pyulog import ULog  # imported here: only `quadlink score` needs it

    path = Path(path)
    try:
        log = ULog(str(path), [TRUTH_TOPIC, ESTIMATE_TOPIC])
    except Exception as e:  # pyulog raises its own and struct errors on a damaged file
        raise TruthLogError(f"{path}: not a readable ULog ({e}): give the .ulg PX4 wrote, whole "
                            f"(SITL: build/px4_sitl_default/rootfs/log/DATE/TIME.ulg)") from e
    topics = {(d.name, d.multi_id): d for d in log.data_list}
    truth = topics.get((TRUTH_TOPIC, 0))
    if truth is None:
        raise TruthLogError(f"{path}: no {TRUTH_TOPIC} in this ULog: PX4 logs it on a simulator "
                            f"(SIH, Gazebo) only; score a flight flown on one, with the log of "
                            f"that flight")
    d = truth.data
    stamp = d.get("timestamp_sample", d["timestamp"])
    stamp = np.where(stamp > 0, stamp, d["timestamp"])  # timestamp_sample left 0 by a publisher
    t_s = np.asarray(stamp, dtype=float) * 1e-6
    pos = np.column_stack([d["x"], d["y"], d["z"]]).astype(float)
    origin = _origin_of(d, -1)
    info = log.msg_info_dict
    autopilot = " ".join(str(info[k]) for k in ("sys_name", "ver_sw_release_str", "ver_sw")
                         if k in info) or None
    est = topics.get((ESTIMATE_TOPIC, 0))
    origins = _origins(est.data) if est is not None else []
    return TruthTrack(source=f"PX4 ULog {TRUTH_TOPIC}", path=str(path), t_s=t_s, pos_ned_m=pos,
                      truth_origin=origin, estimate_origins=origins, autopilot=autopilot)


def _origin_of(d: dict, i: int):
    """(lat, lon, alt) of sample i's reference, or None when the topic says it has none."""
    if not all(k in d for k in ("ref_lat", "ref_lon", "ref_alt")):
        return None
    glob = bool(d["xy_global"][i]) if "xy_global" in d else True
    lat, lon, alt = float(d["ref_lat"][i]), float(d["ref_lon"][i]), float(d["ref_alt"][i])
    if not glob or not np.isfinite([lat, lon, alt]).all() or (lat == 0.0 and lon == 0.0):
        return None
    return (lat, lon, alt)


def _origins(d: dict) -> list:
    """Every change of the estimator's reference, as (boot stamp [s], (lat, lon, alt))."""
    out = []
    for i in range(len(d["timestamp"])):
        o = _origin_of(d, i)
        if o is not None and (not out or out[-1][1] != o):
            out.append((float(d["timestamp"][i]) * 1e-6, o))
    return out
