"""The simulator's ground truth beside the autopilot's estimate: a flight on a simulator is
judged where the vehicle really was (docs/companion.md, "Ground truth").

PX4 SIH and the bundled vehicle publish their true state as HIL_STATE_QUATERNION (id 115)
when asked (SET_MESSAGE_INTERVAL), as PX4 SIH's GROUND_TRUTH stream: lat/lon [degE7] and alt
[mm AMSL] of the true position, stamped time_usec on the autopilot's boot clock, the clock of
LOCAL_POSITION_NED's time_boot_ms. `GroundTruth` asks for it, believes it only from the bound
vehicle (system and component) and only while it is sane, and adds truth_x/y/z to each row of
flight.csv: the truth at that row's estimate stamp, interpolated, in the estimate's own frame
(NWU, from the estimator's origin).

The origin. The truth is a global position; the estimate is local, from the estimator's
origin. HOME_POSITION gives one point in both frames (lat/lon/alt and its local x/y/z, from
the same estimate at the same instant), so the truth is projected around home (PX4's map
projection, quadlink.base.frames, as the bundled vehicle encodes it) and shifted by home's local
position: that constant shift is `truth_origin_offset_m`. It carries nothing of the estimate's
wander (home's global and local coordinates carry the same wander and cancel). Without a
HOME_POSITION the first row aligns the two (its estimate error then is in every row; said).

The loop never sees the truth: it only reaches the log and the metrics.
"""
from __future__ import annotations

import bisect
import math

from pymavlink.dialects.v20 import common as mavlink2

from quadlink.base import frames
from quadlink.companion.messages import message_interval
from quadlink.companion.missionconfig import TELEMETRY_MAX_HZ

TRUTH_MODES = ("auto", "off")
TRUTH_MSG = "HIL_STATE_QUATERNION"
JUMP_M = 1.0             # a sample further than this (plus SPEED_MAX_M_S x the time between) from the last: absurd
SPEED_MAX_M_S = 50.0     # well beyond any multicopter
CLOCK_MAX_S = 2.0        # truth stamped further than this from the estimate's newest stamp: another clock
WAIT_S = 0.5             # a row waits this long (estimate time) for truth stamped at or after it
GAP_MAX_S = 0.5          # never interpolated across a longer gap
STAMP_S = 0.001          # time_boot_ms is truncated to the millisecond
SLOP_S = 2e-6            # time_usec and time_boot_ms of one instant may round apart by a microsecond
RESTART_AFTER = 50       # this many rejections in a row and the track starts again from the newest
KEEP = 1024              # samples kept (a few seconds at 250 Hz)
HOME_LOCAL_MAX_M = 1000.0
NAN3 = (math.nan, math.nan, math.nan)
REASONS = ("foreign", "malformed", "unstamped", "clock", "backwards", "jump")


def _finite(*v) -> bool:
    return all(math.isfinite(x) for x in v)


class GroundTruth:
    """Truth samples in, flight.csv rows out (each with its truth columns). `csv` takes the
    rows (quadlink.companion.flightlog.FlightCsv), `say(text, level)` the notices."""

    def __init__(self, mode: str, csv, say):
        if mode not in TRUTH_MODES:
            raise ValueError(f"--truth must be one of {', '.join(TRUTH_MODES)}, not {mode!r}")
        self.enabled = mode != "off"
        self.csv, self.say = csv, say
        self.t: list[float] = []      # truth stamps [s], increasing
        self.geo: list[tuple] = []    # (lat deg, lon deg, alt m AMSL) at each stamp
        self.pending = []             # (row, estimate stamp [s], estimate NWU position), oldest first
        self.rejected = dict.fromkeys(REASONS, 0)
        self.accepted = 0
        self.restarts = 0
        self._run = 0                 # rejections in a row (backwards, jump)
        self.est_t: float | None = None  # newest LOCAL_POSITION_NED stamp [s]
        self.home = None              # ((lat, lon, alt AMSL), (x, y, z) local NED) from HOME_POSITION
        self.origin = None            # (reference (lat, lon, alt), its local NED): frozen at the first row
        self.origin_from: str | None = None
        self.requests = 0
        self.rows = self.rows_with_truth = 0
        self._ask = None              # (link, vehicle, rate): to ask again once

    # ------------------------------------------------------------------ in

    def request(self, link, mission, rate_hz: float) -> None:
        """Ask the autopilot for its ground truth at the telemetry rate. ArduPilot has none on
        MAVLink (its SITL keeps it in the dataflash log): it is not asked, unless it is the
        bundled vehicle in ArduPilot's clothes (it serves QL_ parameters)."""
        if not self.enabled:
            return
        if mission.profile.name == "ArduPilot" and mission.param("QL_LOCKSTEP_HZ") is None:
            self.say("ground truth: ArduPilot sends none over MAVLink (its SITL's is in the "
                     "dataflash log, SIM2): the flight is judged on its estimate")
            return
        rate = min(rate_hz, TELEMETRY_MAX_HZ)
        self._ask = (link, mission.vehicle, rate)
        self._send()
        self.say(f"ground truth: asked for {TRUTH_MSG} at {rate:g} Hz (a simulator's; the loop "
                 f"flies on the estimate alone)")

    def _send(self) -> None:
        link, vehicle, rate = self._ask
        link.send(message_interval(vehicle, mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, rate))
        self.requests += 1

    def feed(self, msgs, vehicle) -> None:
        """What the link believed, in order; `vehicle` the bound autopilot (sysid, compid)."""
        if not self.enabled:
            return
        for m in msgs:
            kind = m.get_type()
            if kind == TRUTH_MSG:
                self._truth(m, vehicle)
            elif kind == "LOCAL_POSITION_NED":
                if m.get_srcSystem() == vehicle.sysid and m.get_srcComponent() == vehicle.compid:
                    t = m.time_boot_ms / 1000.0
                    self.est_t = t if self.est_t is None else max(self.est_t, t)
            elif kind == "HOME_POSITION":
                self._home(m, vehicle)

    def _home(self, m, vehicle) -> None:
        if m.get_srcSystem() != vehicle.sysid or m.get_srcComponent() != vehicle.compid:
            return
        if (m.latitude == 0 and m.longitude == 0) or not _finite(m.x, m.y, m.z) \
                or max(abs(m.x), abs(m.y), abs(m.z)) > HOME_LOCAL_MAX_M \
                or abs(m.latitude) > 900_000_000 or abs(m.longitude) > 1_800_000_000:
            return
        self.home = ((m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3), (m.x, m.y, m.z))

    def _reject(self, reason: str) -> None:
        self.rejected[reason] += 1

    def _truth(self, m, vehicle) -> None:
        if m.get_srcSystem() != vehicle.sysid or m.get_srcComponent() != vehicle.compid:
            return self._reject("foreign")
        if not (_finite(*m.attitude_quaternion, m.rollspeed, m.pitchspeed, m.yawspeed)
                and abs(m.lat) <= 900_000_000 and abs(m.lon) <= 1_800_000_000
                and abs(m.alt) < 100_000_000 and m.time_usec >= 0):
            return self._reject("malformed")
        if m.time_usec == 0:  # PX4 main (1.18 dev) streams it so: no instant to match it to
            return self._reject("unstamped")
        t = m.time_usec * 1e-6
        if self.est_t is not None and abs(t - self.est_t) > CLOCK_MAX_S:
            return self._reject("clock")
        geo = (m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3)
        if self.t:
            why = None
            if t <= self.t[-1]:
                why = "backwards"
            else:
                d = frames.global_to_ned(*geo, self.geo[-1])
                if math.sqrt(d[0] ** 2 + d[1] ** 2 + d[2] ** 2) > JUMP_M + SPEED_MAX_M_S * (t - self.t[-1]):
                    why = "jump"
            if why is not None:
                self._run += 1
                if self._run < RESTART_AFTER:
                    return self._reject(why)
                # a long run of rejections: the held track was the wrong one (a stray first sample)
                self.restarts += 1
                self.t.clear()
                self.geo.clear()
        self._run = 0
        self.accepted += 1
        self.t.append(t)
        self.geo.append(geo)
        if len(self.t) > 2 * KEEP:
            del self.t[:KEEP], self.geo[:KEEP]
        self._resolve(final=False)

    # ------------------------------------------------------------------ out

    def log(self, row: tuple, est_t_s: float, est_pos_w_m) -> None:
        """A flight.csv row without its truth columns, the stamp of the estimate in it
        (LOCAL_POSITION_NED time_boot_ms [s]) and that estimate's position (NWU)."""
        self.rows += 1
        if not self.enabled:
            self.csv.append(row + NAN3)
            return
        if self.origin is None and self.home is not None:
            self.origin, self.origin_from = self.home, "HOME_POSITION"
        if self.rows == 1 and not self.t and self._ask is not None:
            self._send()  # nothing yet: ask once more (a booting autopilot may have dropped it)
        self.pending.append((row, est_t_s, est_pos_w_m))
        self._resolve(final=False)

    def close(self) -> None:
        """The rows still waiting are written (with what truth there is), and the notices said."""
        self._resolve(final=True)
        if not self.enabled:
            return
        if self.accepted == 0 and self.rows and self._ask is not None:
            if self.rejected["unstamped"]:
                self.say(f"ground truth: the autopilot's {TRUTH_MSG} carry no time stamp (time_usec 0), "
                         f"so none can be matched to the estimate: the flight is judged on the estimate "
                         f"here; score it on the truth from the autopilot's own log: quadlink score "
                         f"LOG_DIR --truth LOG.ulg", "warn")
            else:
                self.say(f"ground truth: no {TRUTH_MSG} arrived: the flight is judged on the "
                         f"autopilot's estimate alone")
        dropped = {k: v for k, v in self.rejected.items() if v}
        if dropped:
            self.say(f"ground truth: {sum(dropped.values())} {TRUTH_MSG} not believed ("
                     + ", ".join(f"{k} {v}" for k, v in dropped.items()) + ")", "warn")

    def _resolve(self, final: bool) -> None:
        while self.pending:
            row, t, pos = self.pending[0]
            geo = self._at(t, final)
            if geo is False:
                return  # its truth is still to come
            del self.pending[0]
            self._write(row, geo, pos)

    def _at(self, t: float, final: bool):
        """The truth at estimate stamp `t` as (lat, lon, alt); None if there is none; False to
        wait for it. A stamp truncated to the millisecond means an instant in [t, t + 1 ms):
        a truth sample there is that instant, else the truth is interpolated at its middle."""
        ts = self.t
        target = t + 0.5 * STAMP_S
        if not ts or ts[-1] < t - SLOP_S:  # no truth at or after this row's instant yet
            newest = self.est_t if self.est_t is not None else t
            recent = bool(ts) and t - ts[-1] < WAIT_S
            if not final and recent and newest - t < WAIT_S:
                return False
            return None
        i = bisect.bisect_left(ts, target)
        for j in (i - 1, i):  # the same instant: the nearest within the millisecond
            if 0 <= j < len(ts) and abs(ts[j] - target) <= 0.5 * STAMP_S + SLOP_S:
                return self.geo[j]
        if i == 0 or i == len(ts) or ts[i] - ts[i - 1] > GAP_MAX_S:
            return None
        a, b = self.geo[i - 1], self.geo[i]
        f = (target - ts[i - 1]) / (ts[i] - ts[i - 1])
        return tuple(x + f * (y - x) for x, y in zip(a, b))

    def _write(self, row: tuple, geo, est_pos_w_m) -> None:
        if geo is None:
            self.csv.append(row + NAN3)
            return
        if self.origin is None:
            # no HOME_POSITION: the first row aligns truth and estimate (its error then stays in)
            self.origin, self.origin_from = (geo, frames.nwu_to_ned(est_pos_w_m)), "first row"
            self.say("ground truth: no HOME_POSITION to align it by: aligned to the estimate at "
                     "the first row (the estimate's error then is in every comparison)", "warn")
        ref, local = self.origin
        n, e, d = frames.global_to_ned(*geo, ref)
        self.rows_with_truth += 1
        self.csv.append(row + frames.ned_to_nwu((n + local[0], e + local[1], d + local[2])))

    def report(self) -> dict:
        """For metrics.json: where the truth came from and what was not believed."""
        off = None if self.origin is None else [v + 0.0 for v in frames.ned_to_nwu(self.origin[1])]  # no -0.0
        heard = self.requests > 0 or self.accepted > 0
        return {"source": TRUTH_MSG if self.enabled and heard else None, "requested": self.requests > 0,
                "samples": self.accepted, "rows": self.rows, "rows_with_truth": self.rows_with_truth,
                "rejected": dict(self.rejected), "restarts": self.restarts,
                "origin_from": self.origin_from, "origin_offset_m": off}


def truth_metrics(log: dict, steady_from_s: float, report: dict) -> dict:
    """The truth-scored figures of a flight log with truth columns (quadlink.truth.metrics,
    the formula `quadlink score` uses too) and the origin offset the live truth removed."""
    import numpy as np

    from quadlink.truth.metrics import truth_figures
    out = {"truth_steady_rms_m": None, "truth_steady_max_m": None, "estimate_vs_truth_rms_m": None,
           "estimate_vs_truth_mean_m": None, "truth_origin_offset_m": report.get("origin_offset_m")}
    if "truth_x" not in log:
        return out
    col = lambda *k: np.column_stack([log[c] for c in k])  # noqa: E731
    out.update(truth_figures(log["t"], col("x", "y", "z"), col("x_ref", "y_ref", "z_ref"),
                             col("truth_x", "truth_y", "truth_z"), steady_from_s))
    return out
