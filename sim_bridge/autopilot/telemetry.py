"""The telemetry scheduler: which message is due on which link (per-link stream intervals,
MAV_CMD_SET/GET_MESSAGE_INTERVAL, REQUEST_MESSAGE and the legacy one-shot requests), and
the encoding of each message from the vehicle state and the autopilot's status.

Rates start from sim.toml [rates.<link>]; SET_MESSAGE_INTERVAL changes them per link (not
persistent: a reboot restores them). A late or just-enabled stream is sent once, never as a
burst. Every time field is simulation time. With a telemetry latency ([imperfections]) the
state-derived messages describe an older `sample` and carry its time, as PX4 stamps a
message with the time of the data in it, not the time it is sent.

HIL_STATE_QUATERNION is the ground truth (the physics' state, never the wandering estimate,
never late), a stream off by default as PX4 SIH's GROUND_TRUTH: SET_MESSAGE_INTERVAL or
REQUEST_MESSAGE 115 (or [rates.<link>]) turn it on.
"""
from __future__ import annotations

import math

from quadlink.base import frames

from .common import ACCEPTED, DENIED, SEV_INFO, UNSUPPORTED, NedView, VehicleState, as_int, i16, mavlink
from .geodesy import local_to_global
from ..personality import Mode
from ..vehicle_config import CONTROL_RATE_HZ, LINK_NAMES, STREAM_NAMES

NEEDS_POSITION = frozenset({"LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "HOME_POSITION"})
STREAM_IDS = {getattr(mavlink, f"MAVLINK_MSG_ID_{n}"): n for n in STREAM_NAMES}
ONE_SHOT_EXTRA = {mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: "AUTOPILOT_VERSION"}
SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
           | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_AHRS
           | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY | mavlink.MAV_SYS_STATUS_PREARM_CHECK)


class Telemetry:
    def __init__(self, ap):
        self.ap = ap  # the Autopilot: config, personality, state, commander, battery, stats, outbox
        self.cfg = ap.cfg
        self.reset_streams()

    # ------------------------------------------------------------------ scheduling

    def reset_streams(self) -> None:
        # link -> name -> [period s or None (off), next due time s]
        self.streams = {link: self._default_streams(link) for link in LINK_NAMES}

    def _default_period(self, link: str, name: str):
        hz = self.cfg.rates.get(link, {}).get(name, 0.0)
        return 1.0 / hz if hz > 0.0 else None

    def _default_streams(self, link: str) -> dict:
        return {name: [self._default_period(link, name), 0.0] for name in STREAM_NAMES}

    def rate_hz(self, link: str, name: str) -> float:
        period = self.streams[link][name][0]
        return 0.0 if period is None else 1.0 / period

    def due(self, now: float, state, force_link: str | None = None, force=(), sample=None,
            truth_x=None) -> None:
        """Queue every stream message due at `now` on every link (at most one of each per
        call), plus the `force`d ones on `force_link` (lockstep's ATTITUDE and LOCAL_POSITION_NED).
        `sample`: the state described when telemetry lags (None: `state`, stamped `now`)."""
        send = self.ap.out.send
        ned = None
        described = state if sample is None else sample
        t_sample = None if sample is None else sample.t_s
        eps = 1e-9
        no_position = not self.ap.estimator.ready(now)
        for link, streams in self.streams.items():
            for name, st in streams.items():
                period = st[0]
                due = period is not None and now + eps >= st[1]
                if due:
                    st[1] += period
                    if st[1] <= now:
                        st[1] = now + period  # late (or just enabled): no burst
                elif not (link == force_link and name in force):
                    continue
                if no_position and name in NEEDS_POSITION:
                    continue  # the estimator has no position yet: nothing to say
                if ned is None:
                    ned = NedView.of(described)
                send(self.encode(name, now, ned, t_sample, truth_x), link)

    # ------------------------------------------------------------------ commands

    def cmd_set_message_interval(self, msg, link, now, p, frame):
        out = self.ap.out
        cmd = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
        mid, interval_us = as_int(p[0]), p[1]
        name = STREAM_IDS.get(mid)
        if name is None:
            out.ack(msg, link, cmd, UNSUPPORTED, None)
            out.statustext(SEV_INFO, f"Message {mid} cannot be streamed")
            return
        if not math.isfinite(interval_us):
            out.ack(msg, link, cmd, DENIED, "SET_MESSAGE_INTERVAL: non-finite interval")
            return
        st = self.streams[link]
        if interval_us == 0:
            period = self._default_period(link, name)
        elif interval_us < 0:
            period = None
        else:
            period = interval_us * 1e-6
            if period < 1.0 / CONTROL_RATE_HZ - 1e-9:
                out.ack(msg, link, cmd, DENIED, f"SET_MESSAGE_INTERVAL: {name} faster than "
                        f"{CONTROL_RATE_HZ:.0f} Hz is not possible")
                return
        st[name] = [period, now]
        out.ack(msg, link, cmd, ACCEPTED)

    def cmd_get_message_interval(self, msg, link, now, p, frame):
        mid = as_int(p[0])
        name = STREAM_IDS.get(mid)
        if name is None:
            interval = 0  # "not available"
        else:
            period = self.streams[link][name][0]
            interval = -1 if period is None else int(round(period * 1e6))
        self.ap.out.ack(msg, link, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, ACCEPTED)
        self.ap.out.send(mavlink.MAVLink_message_interval_message(mid or 0, interval), link)

    def cmd_request_message(self, msg, link, now, p, frame):
        mid = as_int(p[0])
        name = STREAM_IDS.get(mid) or ONE_SHOT_EXTRA.get(mid)
        out = self.ap.out
        if name is None:
            out.ack(msg, link, mavlink.MAV_CMD_REQUEST_MESSAGE, UNSUPPORTED)
            return
        if name in NEEDS_POSITION and not self.ap.estimator.ready(now):
            out.ack(msg, link, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_RESULT_TEMPORARILY_REJECTED,
                    f"{name}: no position estimate yet", SEV_INFO)
            return
        out.ack(msg, link, mavlink.MAV_CMD_REQUEST_MESSAGE, ACCEPTED)
        sample = self.ap.sample
        ned = NedView.of(self.ap.state if sample is None else sample)
        out.send(self.encode(name, now, ned, None if sample is None else sample.t_s, self.ap.truth_x), link)

    def cmd_request_autopilot_version(self, msg, link, now, p, frame):
        self.ap.out.ack(msg, link, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, ACCEPTED)
        self.ap.out.send(self.encode("AUTOPILOT_VERSION", now, None), link)

    def cmd_get_home(self, msg, link, now, p, frame):
        if not self.ap.estimator.ready(now):
            self.ap.out.ack(msg, link, mavlink.MAV_CMD_GET_HOME_POSITION, mavlink.MAV_RESULT_TEMPORARILY_REJECTED,
                            "HOME_POSITION: no position estimate yet", SEV_INFO)
            return
        self.ap.out.ack(msg, link, mavlink.MAV_CMD_GET_HOME_POSITION, ACCEPTED)
        self.ap.out.send(self.encode("HOME_POSITION", now, None), link)

    # ------------------------------------------------------------------ encoding

    def encode(self, name: str, now: float, ned: NedView | None, t_sample: float | None = None,
               truth_x: tuple | None = None):
        """`ned` is the state described, of time `t_sample` (None: now); `truth_x` the true
        12-state for HIL_STATE_QUATERNION (None: the state described)."""
        ap = self.ap
        s = ap.state
        cmdr = ap.commander
        pers = ap.pers
        t_ms = int(now * 1000.0) & 0xFFFFFFFF
        t_us = int(now * 1e6)
        home = self.cfg.home
        if name == "HEARTBEAT":
            base = pers.base_mode_flags(cmdr.mode)
            if cmdr.armed:
                base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            if s.crash_reason:
                status = mavlink.MAV_STATE_EMERGENCY
            elif cmdr.failsafe:
                status = mavlink.MAV_STATE_CRITICAL
            else:
                status = mavlink.MAV_STATE_ACTIVE if cmdr.armed else mavlink.MAV_STATE_STANDBY
            return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, pers.mav_autopilot,
                                                     base, cmdr.custom_mode, status, 3)
        if name == "AUTOPILOT_VERSION":
            return mavlink.MAVLink_autopilot_version_message(
                pers.capabilities, ap.flight_sw_version, 0, 0, 0, list(b"quadlink"), [0] * 8, [0] * 8, 0, 0,
                0x51_4C_00_00_00_00_00_00 | ap.sysid)
        if name == "HOME_POSITION":
            # the real take-off point, in the estimator's local frame (origin above it)
            return mavlink.MAVLink_home_position_message(
                round(home.lat_deg * 1e7), round(home.lon_deg * 1e7), round(home.alt_m * 1000.0),
                0.0, 0.0, ap.estimator.origin_height_m, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, t_us)
        if name == "SYSTEM_TIME":
            return mavlink.MAVLink_system_time_message(int((ap.unix_t0 + now) * 1e6), t_ms)
        bat = ap.battery
        if name == "SYS_STATUS":
            health = SENSORS
            if not ap.estimator.ready(now):
                health &= ~(mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_AHRS)
            if cmdr.arming_refusal(now) is not None and not cmdr.armed:
                health &= ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
            if s.crash_reason:
                health &= ~mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
            return mavlink.MAVLink_sys_status_message(
                SENSORS, SENSORS, health, 0, int(bat.volts() * 1000.0),
                int(bat.amps * 100.0), int(100 * bat.remaining()),
                0, 0, min(ap.stats.setpoints_rejected, 65535), 0, 0, 0)
        if name == "BATTERY_STATUS":
            b = self.cfg.battery
            cell_mv = int(1000.0 * bat.volts() / b.cells)
            volts = [cell_mv] * b.cells + [65535] * (10 - b.cells)
            return mavlink.MAVLink_battery_status_message(
                0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767, volts,
                int(bat.amps * 100.0), int(bat.consumed_mah), -1,
                int(100 * bat.remaining()))
        if name == "EXTENDED_SYS_STATE":
            if s.landed and cmdr.land_detected(now):
                ls = mavlink.MAV_LANDED_STATE_ON_GROUND
            elif cmdr.mode is Mode.TAKEOFF and cmdr.armed:
                ls = mavlink.MAV_LANDED_STATE_TAKEOFF
            elif cmdr.mode in pers.landing_modes and cmdr.armed:
                ls = mavlink.MAV_LANDED_STATE_LANDING
            else:
                ls = mavlink.MAV_LANDED_STATE_IN_AIR
            return mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED, ls)
        if name == "ATTITUDE_TARGET":
            st = s.inner_status
            if not cmdr.armed or not st.rates_tracked:
                mask = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE | 7
            elif not st.attitude_tracked:
                mask = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
            else:
                mask = 0
            q = frames.quat_nwu_to_ned(st.q_sp_nwu) if mask == 0 else ned.q
            r = frames.flu_to_frd(st.rate_sp_flu_rad_s)
            return mavlink.MAVLink_attitude_target_message(t_ms, mask, list(q), r[0], r[1], r[2],
                                                           st.thrust_norm if cmdr.armed else 0.0)
        if name == "HIL_STATE_QUATERNION":
            return self._ground_truth(now, ned if truth_x is None else NedView.of(VehicleState(now, truth_x)))
        if t_sample is not None:  # the data's own time
            t_ms = int(t_sample * 1000.0) & 0xFFFFFFFF
            t_us = int(t_sample * 1e6)
        pos, vel, e = ned.pos, ned.vel, ned.euler
        if name == "ATTITUDE":
            r = ned.rate_frd
            return mavlink.MAVLink_attitude_message(t_ms, e[0], e[1], e[2], r[0], r[1], r[2])
        if name == "ATTITUDE_QUATERNION":
            r = ned.rate_frd
            q = ned.q
            return mavlink.MAVLink_attitude_quaternion_message(t_ms, q[0], q[1], q[2], q[3], r[0], r[1], r[2],
                                                               [0.0, 0.0, 0.0, 0.0])
        if name == "LOCAL_POSITION_NED":  # from the estimator's origin
            return mavlink.MAVLink_local_position_ned_message(t_ms, pos[0], pos[1], pos[2] + ap.estimator.origin_height_m,
                                                              vel[0], vel[1], vel[2])
        lat, lon = local_to_global(pos[0], pos[1], home.lat_deg, home.lon_deg)
        alt_amsl = home.alt_m - pos[2]
        hdg_deg = math.degrees(e[2]) % 360.0
        gs = math.hypot(vel[0], vel[1])
        if name == "GLOBAL_POSITION_INT":
            return mavlink.MAVLink_global_position_int_message(
                t_ms, round(lat * 1e7), round(lon * 1e7), round(alt_amsl * 1000.0), round(-pos[2] * 1000.0),
                i16(vel[0] * 100.0), i16(vel[1] * 100.0), i16(vel[2] * 100.0), int(hdg_deg * 100.0) % 36000)
        if name == "GPS_RAW_INT":
            cog = int(math.degrees(math.atan2(vel[1], vel[0])) % 360.0 * 100.0) % 36000 if gs > 0.1 else 65535
            fix, sats = ap.estimator.gps(now)
            if fix == mavlink.GPS_FIX_TYPE_NO_FIX:  # a receiver without a fix reports no position
                return mavlink.MAVLink_gps_raw_int_message(t_us, fix, 0, 0, 0, 65535, 65535, 0, 65535, sats,
                                                           0, 0, 0, 0, 0, 0)
            return mavlink.MAVLink_gps_raw_int_message(
                t_us, fix, round(lat * 1e7), round(lon * 1e7), round(alt_amsl * 1000.0),
                80, 120, int(gs * 100.0), cog, sats, round(alt_amsl * 1000.0), 500, 800, 200, 0, 0)
        if name == "ALTITUDE":
            up = -pos[2]
            local = up - ap.estimator.origin_height_m
            return mavlink.MAVLink_altitude_message(t_us, alt_amsl, alt_amsl, local, up, up, up)
        if name == "VFR_HUD":
            return mavlink.MAVLink_vfr_hud_message(gs, gs, int(hdg_deg) % 360,
                                                   int(round(100.0 * s.thrust_norm)), alt_amsl, -vel[2])
        raise KeyError(name)

    def _ground_truth(self, now: float, g: NedView):
        """HIL_STATE_QUATERNION as PX4 SIH sends its ground truth: the true attitude, body
        rates, position (lat/lon/alt AMSL from the take-off point, no estimator origin) and
        velocity, stamped now; acceleration = the rotors' specific force along body z."""
        home = self.cfg.home
        lat, lon = local_to_global(g.pos[0], g.pos[1], home.lat_deg, home.lon_deg)
        v = g.vel
        speed_cm_s = min(65535, int(round(100.0 * math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2))))
        v = self.cfg.vehicle
        z_mg = i16(-self.ap.state.thrust_norm * self.ap.thrust_max_n / v.mass_kg / 9.80665 * 1000.0)
        r = g.rate_frd
        return mavlink.MAVLink_hil_state_quaternion_message(
            int(now * 1e6), list(g.q), r[0], r[1], r[2], round(lat * 1e7), round(lon * 1e7),
            round((home.alt_m - g.pos[2]) * 1000.0), i16(g.vel[0] * 100.0), i16(g.vel[1] * 100.0),
            i16(g.vel[2] * 100.0), speed_cm_s, speed_cm_s, 0, 0, z_mg)
