"""The MAVLink parameters the bundled vehicle serves, one table per personality
(`PX4_PARAM_DEFS`, `ARDUPILOT_PARAM_DEFS`: each quantity under the name, and in the unit,
that autopilot gives it): name, where its initial value comes from in SimConfig, range,
whether PARAM_SET may change it, unit."""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from .inner import InnerGains


@dataclass(frozen=True)
class ParamDef:
    name: str
    source: str          # "section.field" of SimConfig, or "derived" (the hover thrust)
    lo: float
    hi: float
    writable: bool
    unit: str
    doc: str
    integer: bool = False  # PARAM_SET must give a whole number (bitmasks)


def _gain_defs():
    out = []
    for f in dataclasses.fields(InnerGains):
        out.append(ParamDef(f.name.upper(), f"gains.{f.name}", f.metadata["lo"], f.metadata["hi"],
                            True, f.metadata["unit"], f.metadata["doc"]))
    return tuple(out)


# Served by both personalities: the simulated vehicle's truth and the simulation's own knobs.
_QL_DEFS: tuple[ParamDef, ...] = (
    ParamDef("QL_SP_RATE_MAX", "limits.rate_max_rad_s", 0.5, 50.0, True, "rad/s",
             "body-rate setpoints above this are rejected"),
    ParamDef("QL_LOCKSTEP_HZ", "timing.lockstep_hz", 1.0, 1000.0, True, "Hz",
             "lockstep: each setpoint advances the simulation by 1/QL_LOCKSTEP_HZ (1000/N)"),
)
_TRUTH_DEFS: tuple[ParamDef, ...] = (
    ParamDef("QL_MASS_KG", "vehicle.mass_kg", 0.0, math.inf, False, "kg", "vehicle mass"),
    ParamDef("QL_ROT_MAX", "vehicle.rotor_speed_max_rad_s", 0.0, math.inf, False, "rad/s",
             "maximum rotor speed w_max"),
    ParamDef("QL_KP", "vehicle.kp_n_s2", 0.0, math.inf, False, "N s^2", "rotor thrust coefficient"),
    ParamDef("QL_CD", "vehicle.cd_nm_s2", 0.0, math.inf, False, "N m s^2", "rotor drag coefficient"),
    ParamDef("QL_ARM_M", "vehicle.arm_m", 0.0, math.inf, False, "m", "arm length l"),
)

PX4_PARAM_DEFS: tuple[ParamDef, ...] = (
    ParamDef("COM_OF_LOSS_T", "failsafe.offboard_loss_timeout_s", 0.1, 60.0, True, "s",
             "offboard setpoint timeout: no setpoint this long in OFFBOARD -> Hold"),
    ParamDef("QL_OF_LAND_T", "failsafe.offboard_loss_land_delay_s", 0.0, 3600.0, True, "s",
             "after an offboard loss, hold this long, then land"),
    ParamDef("COM_DISARM_LAND", "failsafe.disarm_after_land_s", -1.0, 20.0, True, "s",
             "auto-disarm this long after landing (< 0: never)"),
    ParamDef("LNDMC_TRIG_TIME", "failsafe.land_detector_s", 0.0, 10.0, True, "s",
             "land detector: on the ground this long before it is landed (PX4: 1; 0: at touchdown)"),
    ParamDef("COM_DISARM_PRFLT", "failsafe.disarm_preflight_s", -1.0, 60.0, True, "s",
             "auto-disarm when armed on the ground without taking off (< 0: never)"),
    ParamDef("QL_ARM_TILT", "failsafe.arm_max_tilt_deg", 1.0, 90.0, True, "deg",
             "arming refused above this tilt"),
    ParamDef("MIS_TAKEOFF_ALT", "flight.takeoff_alt_m", 0.5, 100.0, True, "m",
             "takeoff altitude above home when MAV_CMD_NAV_TAKEOFF gives none"),
    ParamDef("MPC_TKO_SPEED", "flight.takeoff_speed_m_s", 0.3, 5.0, True, "m/s", "takeoff climb rate"),
    ParamDef("MPC_LAND_SPEED", "flight.land_speed_m_s", 0.2, 1.8, True, "m/s",
             "landing descent rate (the physics calls > 2 m/s touchdowns a crash)"),
    ParamDef("MPC_LAND_ALT1", "flight.land_alt1_m", 0.0, 122.0, True, "m",
             "LAND: above this height the descent is MPC_Z_VEL_MAX_DN"),
    ParamDef("MPC_LAND_ALT2", "flight.land_alt2_m", 0.0, 122.0, True, "m",
             "LAND: below this height the descent is MPC_LAND_SPEED (linear in between)"),
    ParamDef("RTL_RETURN_ALT", "flight.rtl_return_alt_m", 1.0, 200.0, True, "m",
             "return altitude above home"),
    ParamDef("MPC_ACC_HOR", "flight.goto_acc_m_s2", 0.5, 10.0, True, "m/s^2",
             "acceleration of AUTO-mode goto lines (reposition, RTL)"),
) + _QL_DEFS + (
    ParamDef("MPC_THR_HOVER", "derived", 0.0, 1.0, False, "",
             "hover thrust, normalized: m g / F_max"),
) + _TRUTH_DEFS + _gain_defs()

# ArduCopter names and units. The inner loops are PX4-style and keep their gains in sim.toml
# [gains]: ArduPilot's ATC_*/PSC_* gains have other structures and units, so none is served.
ARDUPILOT_PARAM_DEFS: tuple[ParamDef, ...] = (
    ParamDef("GUID_OPTIONS", "ardupilot.guid_options", 0.0, 255.0, True, "",
             "GUIDED options bitmask; bit 3 (8): SET_ATTITUDE_TARGET thrust is thrust, else a climb rate",
             integer=True),
    ParamDef("GUID_TIMEOUT", "ardupilot.guid_timeout_s", 0.1, 5.0, True, "s",
             "GUIDED: attitude/rate setpoints older than this level the vehicle with zero climb rate"),
    ParamDef("ATC_ANGLE_BOOST", "ardupilot.atc_angle_boost", 0.0, 1.0, True, "",
             "1: thrust (also GUID_OPTIONS 8 thrust) is divided by cos(tilt of the attitude target)",
             integer=True),
    ParamDef("MOT_THST_HOVER", "derived", 0.0, 1.0, False, "",
             "hover thrust, normalized: m g / F_max (the truth, as if learned with MOT_HOVER_LEARN)"),
    ParamDef("WPNAV_SPEED_UP", "ardupilot.wpnav_speed_up_cm_s", 10.0, 1000.0, True, "cm/s",
             "climb speed of takeoff and goto lines; climb rate of SET_ATTITUDE_TARGET thrust = 1"),
    ParamDef("WPNAV_SPEED_DN", "ardupilot.wpnav_speed_dn_cm_s", 10.0, 500.0, True, "cm/s",
             "descent speed of goto lines; descent rate of SET_ATTITUDE_TARGET thrust = 0"),
    ParamDef("WPNAV_SPEED", "ardupilot.wpnav_speed_cm_s", 20.0, 2000.0, True, "cm/s",
             "horizontal speed of RTL and reposition lines"),
    ParamDef("WPNAV_ACCEL", "ardupilot.wpnav_accel_cm_s2", 50.0, 500.0, True, "cm/s/s",
             "acceleration of RTL and reposition lines"),
    ParamDef("LAND_SPEED", "ardupilot.land_speed_cm_s", 30.0, 200.0, True, "cm/s",
             "descent speed of LAND and of RTL's final descent"),
    ParamDef("RTL_ALT", "ardupilot.rtl_alt_cm", 200.0, 300000.0, True, "cm",
             "return altitude above home"),
    ParamDef("DISARM_DELAY", "ardupilot.disarm_delay_s", 0.0, 127.0, True, "s",
             "auto-disarm this long after landing or arming without taking off (0: never); LAND "
             "disarms on touchdown"),
    ParamDef("ANGLE_MAX", "ardupilot.angle_max_cdeg", 1000.0, 8000.0, True, "cdeg",
             "arming refused above this tilt (\"Arm: Leaning\")"),
    ParamDef("LAND_ALT_LOW", "ardupilot.land_alt_low_cm", 100.0, 10000.0, True, "cm",
             "LAND descends at LAND_SPEED below this height, faster above"),
    ParamDef("LAND_SPEED_HIGH", "ardupilot.land_speed_high_cm_s", 0.0, 2500.0, True, "cm/s",
             "LAND's descent above LAND_ALT_LOW (0: WPNAV_SPEED_DN)"),
    ParamDef("PILOT_SPEED_UP", "ardupilot.pilot_speed_up_cm_s", 50.0, 500.0, True, "cm/s",
             "LOITER / ALT_HOLD climb rate at full throttle"),
    ParamDef("PILOT_SPEED_DN", "ardupilot.pilot_speed_dn_cm_s", 0.0, 500.0, True, "cm/s",
             "LOITER / ALT_HOLD descent rate at minimum throttle (0: PILOT_SPEED_UP)"),
) + _QL_DEFS + _TRUTH_DEFS

PARAM_DEFS = PX4_PARAM_DEFS  # the default personality's table
PARAM_BY_NAME = {d.name: d for d in PARAM_DEFS}
assert all(len(d.name) <= 16 for d in PX4_PARAM_DEFS + ARDUPILOT_PARAM_DEFS), \
    "MAVLink param ids are at most 16 characters"
