"""ArduPilot's dataflash log (.BIN) as a truth track, read with pymavlink's DFReader.

ArduPilot SITL logs its true state as SIM2: PN/PE/PD [m] NED from the simulator's home (where
it started), stamped TimeUS on the autopilot's boot clock (the clock of LOCAL_POSITION_NED's
time_boot_ms). The simulator's home in lat/lon/alt follows from SIM (the true position in
lat/lon/alt, logged beside it); the estimate's origin is ORGN type 0 (the EKF's origin)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from quadlink.base import frames
from quadlink.truth.track import TruthLogError, TruthTrack

MAGIC = b"\xa3\x95"
TRUTH_MSG = "SIM2"
EKF_ORIGIN = 0  # ORGN Type: 0 the EKF's origin, 1 the AHRS home
LATLON_STEP_DEG = 1e-7  # dataflash 'L' fields: lat/lon as whole 1e-7 deg


def is_dataflash(head: bytes) -> bool:
    return head.startswith(MAGIC)


def read_dataflash(path: Path | str) -> TruthTrack:
    from pymavlink import DFReader

    path = Path(path)
    try:
        log = DFReader.DFReader_binary(str(path), zero_time_base=False)
    except Exception as e:
        raise TruthLogError(f"{path}: not a readable dataflash log ({e}): give the .BIN "
                            f"ArduPilot wrote, whole (SITL: logs/NNNNNNNN.BIN in its working "
                            f"directory)") from e
    t, pos, sim, origins, autopilot = [], [], [], [], None
    while True:
        try:
            m = log.recv_match(type=[TRUTH_MSG, "SIM", "ORGN", "MSG"])
        except Exception as e:  # a record cut short at the end of a file still being written
            if t:
                break
            raise TruthLogError(f"{path}: dataflash log unreadable ({e}): give the whole .BIN") from e
        if m is None:
            break
        kind = m.get_type()
        if kind == TRUTH_MSG:
            t.append(m.TimeUS * 1e-6)
            pos.append((m.PN, m.PE, m.PD))
        elif kind == "SIM":
            sim.append((m.TimeUS * 1e-6, m.Lat, m.Lng, m.Alt))
        elif kind == "ORGN" and m.Type == EKF_ORIGIN and not (m.Lat == 0 and m.Lng == 0):
            o = (float(m.Lat), float(m.Lng), float(m.Alt))
            if not origins or origins[-1][1] != o:
                origins.append((m.TimeUS * 1e-6, o))
        elif kind == "MSG" and autopilot is None and str(m.Message).startswith("Ardu"):
            autopilot = str(m.Message)
    if not t:
        raise TruthLogError(f"{path}: no {TRUTH_MSG} in this dataflash log: ArduPilot logs it "
                            f"on SITL only; score a flight flown on SITL, with the log of that flight")
    t_s, pos = np.asarray(t), np.asarray(pos, dtype=float)
    return TruthTrack(source=f"ArduPilot dataflash {TRUTH_MSG}", path=str(path), t_s=t_s,
                      pos_ned_m=pos, truth_origin=_sim_home(t_s, pos, sim),
                      estimate_origins=origins, autopilot=autopilot)


def _sim_home(t_s, pos, sim):
    """The simulator's home (lat, lon, alt) from SIM's true lat/lon/alt and SIM2's position
    from home at the same instants: the median over the samples. SIM's lat/lon are whole
    1e-7 deg (about a centimetre), cut toward zero from the simulator's own doubles, so each is
    half a step short on average: added back, or the home sits 4-6 mm off in each axis (seen
    in every ArduCopter 4.7 SITL log: the median home 0.5e-7 deg nearer zero than --home)."""
    if not sim:
        return None
    homes = []
    for ts, lat, lon, alt in sim:
        lat, lon = lat + math.copysign(0.5 * LATLON_STEP_DEG, lat), lon + math.copysign(0.5 * LATLON_STEP_DEG, lon)
        i = int(np.searchsorted(t_s, ts))
        if i < len(t_s) and abs(t_s[i] - ts) < 1e-3:
            n, e, d = pos[i]
            hlat, hlon = frames.local_to_global(-n, -e, lat, lon)
            homes.append((hlat, hlon, alt + d))
    if not homes:
        return None
    return tuple(float(v) for v in np.median(np.asarray(homes), axis=0))
