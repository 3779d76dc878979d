"""The position estimate as a real autopilot's EKF has it (sim.toml [estimator]).

- Readiness: for `ready_delay_s` after boot the estimator has no position. The vehicle sends
  no LOCAL_POSITION_NED, GLOBAL_POSITION_INT or HOME_POSITION, GPS_RAW_INT's fix and satellite
  count rise (no fix for the first third, 2D for the second, 3D after), SYS_STATUS shows GPS
  and AHRS unhealthy, arming is refused, and a pre-arm failure in the personality's words
  ("PreArm: ..." / "Preflight Fail: ...") is said at boot and every `prearm_text_interval_s`.
  As ArduCopter, EKF_STATUS_REPORT (ardupilotmega dialect) goes out at 1 Hz, its flags not
  ready until then (sent only when a delay is configured: clients on the common dialect
  would not know it).
- Origin: the local frame's origin sits `origin_height_m` above the take-off point, as
  PX4's EKF origin can (LOCAL_POSITION_NED z of the vehicle on the ground is +origin_height_m;
  SET_POSITION_TARGET_LOCAL_NED is read in the same frame; HOME_POSITION keeps the real
  take-off point, at local z = +origin_height_m).
"""
from __future__ import annotations


from pymavlink.dialects.v20 import ardupilotmega as apm

from .common import SEV_CRITICAL, SEV_INFO, mavlink

EKF_STATUS_PERIOD_S = 1.0
_EKF_READY = (apm.EKF_ATTITUDE | apm.EKF_VELOCITY_HORIZ | apm.EKF_VELOCITY_VERT | apm.EKF_POS_HORIZ_REL
              | apm.EKF_POS_HORIZ_ABS | apm.EKF_POS_VERT_ABS | apm.EKF_PRED_POS_HORIZ_REL
              | apm.EKF_PRED_POS_HORIZ_ABS)
_EKF_WAITING = apm.EKF_ATTITUDE | apm.EKF_VELOCITY_VERT | apm.EKF_POS_VERT_ABS | apm.EKF_CONST_POS_MODE
GPS_SATS_READY = 12


class Estimator:
    def __init__(self, ap):
        self.ap = ap  # the Autopilot: config, personality, outbox
        self.settings = ap.cfg.estimator
        self.origin_height_m = self.settings.origin_height_m
        self.reset()

    def reset(self) -> None:
        self._next_text_t = 0.0
        self._next_ekf_t = 0.0
        self._was_ready = self.settings.ready_delay_s <= 0.0

    def ready(self, now: float) -> bool:
        return now >= self.settings.ready_delay_s

    def fraction(self, now: float) -> float:
        """How much of the readiness delay has gone, 0 .. 1."""
        d = self.settings.ready_delay_s
        return 1.0 if d <= 0.0 else min(1.0, max(0.0, now / d))

    def gps(self, now: float) -> tuple[int, int]:
        """(GPS_FIX_TYPE, satellites visible) as the receiver acquires."""
        f = self.fraction(now)
        if f >= 1.0:
            return mavlink.GPS_FIX_TYPE_3D_FIX, GPS_SATS_READY
        sats = int(f * (GPS_SATS_READY - 2))
        if f < 1.0 / 3.0:
            return mavlink.GPS_FIX_TYPE_NO_FIX, sats
        if f < 2.0 / 3.0:
            return mavlink.GPS_FIX_TYPE_2D_FIX, sats
        return mavlink.GPS_FIX_TYPE_3D_FIX, sats

    def not_ready_reason(self, now: float) -> str | None:
        if self.ready(now):
            return None
        left = self.settings.ready_delay_s - now
        return f"{self.ap.pers.not_ready_text(self.fraction(now))} (estimator ready in {left:.0f} s)"

    def tick(self, now: float, armed: bool) -> None:
        out = self.ap.out
        if not self.ready(now):
            if now >= self._next_text_t and not armed:
                out.statustext(SEV_CRITICAL, self.ap.pers.not_ready_text(self.fraction(now)))
                self._next_text_t = now + self.settings.prearm_text_interval_s
        elif not self._was_ready:
            self._was_ready = True
            out.statustext(SEV_INFO, "Position estimate ready")
        if self.settings.ready_delay_s > 0.0 and self.ap.pers.name == "ardupilot" and now >= self._next_ekf_t:
            self._next_ekf_t = now + EKF_STATUS_PERIOD_S
            flags = _EKF_READY if self.ready(now) else _EKF_WAITING
            var = 0.1 if self.ready(now) else 1.0
            out.send(apm.MAVLink_ekf_status_report_message(flags, var, var, var, var, 0.0, 0.0))

    def to_true_ned_z(self, z_local_m: float) -> float:
        """A local-frame NED z (from the estimator's origin) as NED z from the take-off point."""
        return z_local_m - self.origin_height_m


