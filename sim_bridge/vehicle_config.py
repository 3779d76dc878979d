"""Vehicle-side settings of the bundled MAVLink vehicle (configs/sim.toml) and its parameters.

The physical truth comes from configs/vehicle.toml (`vehicle_file` in sim.toml, relative to
sim.toml), with sim.toml's own [vehicle] keys on top; quadlink.cli.sim.apply_scenario replaces it with a scenario's true vehicle and
disturbance (the glue does that, so sim_bridge never imports the scenario loader, which
imports controllers).
Every table is a frozen dataclass; unknown keys are rejected with file, line and key
(quadlink.base.config). The MAVLink parameters the vehicle serves, one table per
personality, are in sim_bridge/param_defs.py (re-exported here); every setting a parameter
holds is checked against its parameter's range on load.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

from quadlink.base.config import CONFIG_DIR, ConfigError, build_dataclass, load_toml, suggest, where

from . import disturbances
from .imperfections import Imperfections
from .inner import InnerGains
from .param_defs import (ARDUPILOT_PARAM_DEFS, PARAM_BY_NAME, PARAM_DEFS, PX4_PARAM_DEFS,  # noqa: F401
                         ParamDef)
from .params import VehicleParams

SIM_FILE = CONFIG_DIR / "sim.toml"

# Telemetry the vehicle can stream (and send once on MAV_CMD_REQUEST_MESSAGE).
STREAM_NAMES = ("HEARTBEAT", "SYS_STATUS", "BATTERY_STATUS", "ATTITUDE", "ATTITUDE_QUATERNION",
                "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "GPS_RAW_INT", "HOME_POSITION",
                "EXTENDED_SYS_STATE", "ALTITUDE", "ATTITUDE_TARGET", "VFR_HUD", "SYSTEM_TIME",
                "HIL_STATE_QUATERNION")  # the last: the ground truth, as PX4 SIH's GROUND_TRUTH stream
LINK_NAMES = ("api", "gcs")
CONTROL_RATE_HZ = 250.0  # inner loops, failsafe logic and real-time pacing tick
PHYSICS_RATE_HZ = 1000.0


AUTOPILOTS = ("px4", "ardupilot")


@dataclass(frozen=True)
class Links:
    bind_host: str = "127.0.0.1"     # PX4 binds 0.0.0.0; local by default, see docs/vehicle.md
    remote_host: str = "127.0.0.1"   # where each link sends until someone speaks to it
    # PX4 personality: PX4 SITL's two UDP links
    api_bind_port: int = 14580
    api_remote_port: int = 14540
    gcs_bind_port: int = 18570
    gcs_remote_port: int = 14550
    # ArduPilot personality: ArduCopter SITL's MAVLink over TCP (SERIAL0, a server) and a UDP
    # link sending to a ground station (MAVProxy's / QGC's 14550)
    tcp_port: int = 5760
    udp_bind_port: int = 0
    udp_remote_port: int = 14550

    def __post_init__(self) -> None:
        for name in ("api_bind_port", "api_remote_port", "gcs_bind_port", "gcs_remote_port",
                     "tcp_port", "udp_bind_port", "udp_remote_port"):
            v = getattr(self, name)
            if name.endswith("remote_port"):  # a destination: port 0 cannot be sent to
                if not (1 <= v < 65536):
                    raise ValueError(f"{name} must be a port in [1, 65535], not {v}")
            elif not (0 <= v < 65536):
                raise ValueError(f"{name} must be a port in [0, 65535] (0: any free port), not {v}")


@dataclass(frozen=True)
class Identity:
    system_id: int = 1
    component_id: int = 1
    # AUTOPILOT_VERSION.flight_sw_version of each personality, "major.minor.patch". PX4 1.14
    # removed SET_ACTUATOR_CONTROL_TARGET: with px4_version >= 1.14 the vehicle rejects it.
    px4_version: str = "1.13.3"
    ardupilot_version: str = "4.7.0"

    def __post_init__(self) -> None:
        for name in ("system_id", "component_id"):
            if not (1 <= getattr(self, name) <= 255):
                raise ValueError(f"{name} must be in [1, 255], not {getattr(self, name)!r}")
        for name in ("px4_version", "ardupilot_version"):
            parse_version(getattr(self, name), name)


def parse_version(text: str, name: str = "version") -> tuple[int, int, int]:
    """"1.15.4" -> (1, 15, 4); each part 0..255 (one byte of flight_sw_version)."""
    parts = text.split(".") if isinstance(text, str) else []
    if len(parts) != 3 or not all(p.isdigit() and int(p) <= 255 for p in parts):
        raise ValueError(f"{name} must be \"major.minor.patch\" with parts 0..255 (e.g. \"1.15.4\"), "
                         f"not {text!r}")
    return int(parts[0]), int(parts[1]), int(parts[2])


def flight_sw_version(version: tuple[int, int, int]) -> int:
    """As PX4 and ArduPilot encode it: major << 24 | minor << 16 | patch << 8 | type, type 255
    = FIRMWARE_VERSION_TYPE_OFFICIAL."""
    major, minor, patch = version
    return (major << 24) | (minor << 16) | (patch << 8) | 255


@dataclass(frozen=True)
class Home:
    lat_deg: float = 47.397742   # PX4 SITL's default home (Zurich)
    lon_deg: float = 8.545594
    alt_m: float = 488.0         # AMSL

    def __post_init__(self) -> None:
        if not (-85.0 < self.lat_deg < 85.0 and -180.0 <= self.lon_deg <= 180.0):
            raise ValueError("home lat_deg must be in (-85, 85) and lon_deg in [-180, 180]")


@dataclass(frozen=True)
class Timing:
    lockstep_hz: float = 100.0         # QL_LOCKSTEP_HZ: sim time per received setpoint = 1/this
    lockstep_fallback_s: float = 1.0   # wall time without a setpoint before real-time pacing
    status_interval_s: float = 2.0     # progress line period of `quadlink sim` (wall)
    spin_s: float = 0.0                # busy-wait before each real-time deadline (0: sleep only)

    def __post_init__(self) -> None:
        try:
            check_lockstep_hz(self.lockstep_hz)
        except ValueError as e:
            raise ValueError(f"lockstep_hz: {e}") from None
        if not (0.05 <= self.lockstep_fallback_s <= 60.0):
            raise ValueError("lockstep_fallback_s must be in [0.05, 60] s")
        if not (0.0 <= self.spin_s <= 0.002):
            raise ValueError("spin_s must be in [0, 0.002] s")


def check_lockstep_hz(hz: float) -> int:
    """Physics steps per lockstep step; 1000/hz must be a whole number of 1 ms steps."""
    if not (math.isfinite(hz) and 1.0 <= hz <= PHYSICS_RATE_HZ):
        raise ValueError(f"lockstep rate must be in [1, {PHYSICS_RATE_HZ:.0f}] Hz, not {hz!r}")
    n = PHYSICS_RATE_HZ / hz
    if abs(n - round(n)) > 1e-9:
        raise ValueError(f"lockstep rate {hz:g} Hz is not a whole number of 1 ms physics steps "
                         f"(use 1000/N: 50, 100, 200, 250, 500 ...)")
    return int(round(n))


@dataclass(frozen=True)
class Estimator:
    """The position estimate as a real autopilot's EKF has it: not ready for `ready_delay_s`
    after boot (no LOCAL_POSITION_NED, GPS fix rising, arming refused), and its local origin
    `origin_height_m` above the take-off point (PX4's EKF origin can sit 1-2 m up)."""

    ready_delay_s: float = 0.0            # 0: ready at boot
    origin_height_m: float = 0.0          # LOCAL_POSITION_NED z of the take-off point is +this
    prearm_text_interval_s: float = 30.0  # "PreArm: ..." / "Preflight Fail: ..." repeated this often

    def __post_init__(self) -> None:
        if not (0.0 <= self.ready_delay_s <= 600.0):
            raise ValueError(f"ready_delay_s must be in [0, 600] s, not {self.ready_delay_s!r}")
        if not (-100.0 <= self.origin_height_m <= 100.0):
            raise ValueError(f"origin_height_m must be in [-100, 100] m, not {self.origin_height_m!r}")
        if not (1.0 <= self.prearm_text_interval_s <= 600.0):
            raise ValueError(f"prearm_text_interval_s must be in [1, 600] s, not {self.prearm_text_interval_s!r}")


@dataclass(frozen=True)
class Reboot:
    """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN and brown-outs: the vehicle is silent (no heartbeat,
    input ignored, motors off) for `outage_s`, then boots with time_boot_ms from zero."""

    outage_s: float = 0.0        # real autopilots: ~1 s (0: back at once)
    brownout_at_s: float = 0.0   # > 0: brown out once, this long after power-on (a test hook)

    def __post_init__(self) -> None:
        if not (0.0 <= self.outage_s <= 60.0):
            raise ValueError(f"outage_s must be in [0, 60] s, not {self.outage_s!r}")
        if not (0.0 <= self.brownout_at_s <= 86400.0):
            raise ValueError(f"brownout_at_s must be in [0, 86400] s (0: never), not {self.brownout_at_s!r}")


@dataclass(frozen=True)
class Failsafe:
    offboard_loss_timeout_s: float = 1.0     # COM_OF_LOSS_T
    offboard_loss_land_delay_s: float = 5.0  # QL_OF_LAND_T: hold this long, then land
    offboard_entry_fresh_s: float = 0.5      # a setpoint this recent is needed (the > 2 Hz rule)
    disarm_after_land_s: float = 2.0         # COM_DISARM_LAND (< 0: never)
    disarm_preflight_s: float = 10.0         # COM_DISARM_PRFLT: armed but never took off (< 0: never)
    arm_max_tilt_deg: float = 30.0           # QL_ARM_TILT: arming refused above this tilt
    # LNDMC_TRIG_TIME: PX4's land detector declares "landed" after this long on the ground
    # (PX4's default: 1 s; 0: at touchdown). Landed state, disarm rule and COM_DISARM_LAND wait for it.
    land_detector_s: float = 0.0


@dataclass(frozen=True)
class Flight:
    takeoff_alt_m: float = 2.5       # MIS_TAKEOFF_ALT, above home
    takeoff_speed_m_s: float = 1.5   # MPC_TKO_SPEED
    land_speed_m_s: float = 0.7      # MPC_LAND_SPEED
    land_alt1_m: float = 10.0        # MPC_LAND_ALT1: LAND descends at MPC_Z_VEL_MAX_DN above this ...
    land_alt2_m: float = 5.0         # MPC_LAND_ALT2: ... slowing linearly to MPC_LAND_SPEED at this
    rtl_return_alt_m: float = 10.0   # RTL_RETURN_ALT, above home
    goto_acc_m_s2: float = 3.0       # MPC_ACC_HOR: acceleration of AUTO-mode straight lines
    takeoff_accept_m: float = 0.15   # takeoff done within this of the target altitude


@dataclass(frozen=True)
class Limits:
    """Setpoints beyond these are rejected (counted, STATUSTEXT), never clamped."""

    rate_max_rad_s: float = 10.0      # QL_SP_RATE_MAX: body-rate setpoints
    pos_max_m: float = 10000.0        # |x|, |y|, |z| of position setpoints (NED from home)
    vel_max_m_s: float = 30.0
    acc_max_m_s2: float = 50.0
    quat_norm_tol: float = 0.1        # |  |q| - 1 | above this is rejected; below, normalised


@dataclass(frozen=True)
class ArduPilotSettings:
    """Initial values of the ArduCopter parameters the ArduPilot personality serves, in
    ArduPilot's own units (ArduCopter 4.2+ defaults)."""

    guid_options: int = 0               # GUID_OPTIONS bitmask; bit 3 (8): SET_ATTITUDE_TARGET thrust is thrust
    guid_timeout_s: float = 3.0         # GUID_TIMEOUT: GUIDED setpoints older than this time out
    wpnav_speed_up_cm_s: float = 250.0  # WPNAV_SPEED_UP: takeoff climb, thrust = 1 in climb-rate mode
    wpnav_speed_dn_cm_s: float = 150.0  # WPNAV_SPEED_DN: thrust = 0 in climb-rate mode
    wpnav_speed_cm_s: float = 500.0     # WPNAV_SPEED: horizontal speed of RTL and reposition lines
    wpnav_accel_cm_s2: float = 250.0    # WPNAV_ACCEL
    land_speed_cm_s: float = 50.0       # LAND_SPEED
    rtl_alt_cm: float = 1500.0          # RTL_ALT
    disarm_delay_s: float = 10.0        # DISARM_DELAY: auto-disarm on the ground (0: never)
    angle_max_cdeg: float = 3000.0      # ANGLE_MAX: arming refused ("Leaning") above this tilt
    atc_angle_boost: int = 1            # ATC_ANGLE_BOOST: GUIDED thrust (GUID_OPTIONS 8) divided by cos(tilt)
    land_alt_low_cm: float = 1000.0     # LAND_ALT_LOW: LAND descends faster above this
    land_speed_high_cm_s: float = 0.0   # LAND_SPEED_HIGH: descent above LAND_ALT_LOW (0: WPNAV_SPEED_DN)
    pilot_speed_up_cm_s: float = 250.0  # PILOT_SPEED_UP: LOITER / ALT_HOLD climb at full throttle
    pilot_speed_dn_cm_s: float = 0.0    # PILOT_SPEED_DN: descent at minimum throttle (0: PILOT_SPEED_UP)
    # The pilot's throttle stick, 0 (minimum) .. 1 (full); LOITER and ALT_HOLD take their climb
    # rate from it. 0.5: centred, they hold altitude. A companion-only vehicle (no RC, or RC
    # throttle at minimum) is 0: they descend at PILOT_SPEED_DN, as ArduCopter does.
    rc_throttle: float = 0.5
    # As ArduCopter (AP_Arming_Copter::disarm), refuse a GCS/companion disarm until the land
    # detector is sure (1 s on the ground); false: as soon as the vehicle touches down.
    disarm_needs_land_complete: bool = False

    def __post_init__(self) -> None:
        if not (0 <= self.guid_options < 256):
            raise ValueError("guid_options must be a bitmask in [0, 255]")
        if not (0.0 <= self.rc_throttle <= 1.0):
            raise ValueError(f"rc_throttle must be in [0, 1] (0: minimum, 0.5: centred), not {self.rc_throttle!r}")


@dataclass(frozen=True)
class Battery:
    cells: int = 4
    capacity_mah: float = 5000.0
    cell_full_v: float = 4.2
    cell_empty_v: float = 3.5
    idle_current_a: float = 0.5
    full_thrust_current_a: float = 40.0

    def __post_init__(self) -> None:
        if not (1 <= self.cells <= 10):
            raise ValueError("battery cells must be in [1, 10]")


@dataclass(frozen=True)
class SimConfig:
    autopilot: str = "px4"  # the personality on MAVLink: "px4" or "ardupilot" (sim_bridge/personality/)
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    links: Links = field(default_factory=Links)
    identity: Identity = field(default_factory=Identity)
    home: Home = field(default_factory=Home)
    timing: Timing = field(default_factory=Timing)
    failsafe: Failsafe = field(default_factory=Failsafe)
    estimator: Estimator = field(default_factory=Estimator)
    reboot: Reboot = field(default_factory=Reboot)
    flight: Flight = field(default_factory=Flight)
    limits: Limits = field(default_factory=Limits)
    battery: Battery = field(default_factory=Battery)
    ardupilot: ArduPilotSettings = field(default_factory=ArduPilotSettings)
    gains: InnerGains = field(default_factory=InnerGains)
    imperfections: Imperfections = field(default_factory=Imperfections)
    rates: dict = field(default_factory=dict)  # link -> {message name: Hz}
    disturbance_table: object = None
    wind_table: object = None  # a scenario's [wind] (drag on the airspeed)
    scenario_name: str = ""
    path: Path | None = None

    def __post_init__(self) -> None:
        if self.autopilot not in AUTOPILOTS:
            raise ValueError(f"autopilot must be one of {', '.join(AUTOPILOTS)}, not {self.autopilot!r}")

    def disturbance(self):
        return disturbances.from_config(self.disturbance_table, f"{self.scenario_name or 'sim'}: [disturbance]")

    def wind(self):
        if self.wind_table is None:
            return None
        return disturbances.wind_from_config(self.wind_table, f"{self.scenario_name or 'sim'}: [wind]")

    def with_ports(self, **ports) -> "SimConfig":
        return dataclasses.replace(self, links=dataclasses.replace(self.links, **ports))

    def with_autopilot(self, autopilot: str) -> "SimConfig":
        return dataclasses.replace(self, autopilot=autopilot)


_TABLES = {"links": Links, "identity": Identity, "home": Home, "timing": Timing,
           "failsafe": Failsafe, "estimator": Estimator, "reboot": Reboot, "flight": Flight, "limits": Limits, "battery": Battery,
           "ardupilot": ArduPilotSettings, "gains": InnerGains, "imperfections": Imperfections}
TOP_KEYS = set(_TABLES) | {"vehicle_file", "vehicle", "rates", "autopilot"}


def load_sim_config(path: Path | str | None = None) -> SimConfig:
    """configs/sim.toml (or `path`), validated; the vehicle file it names is loaded too."""
    path = Path(path) if path else SIM_FILE
    data = load_toml(path)
    for k in data:
        if k not in TOP_KEYS:
            raise ConfigError(f"{where(path, k)}: unknown table or key{suggest(k, TOP_KEYS)}")
    kwargs = {}
    for key, cls in _TABLES.items():
        kwargs[key] = build_dataclass(cls, data.get(key, {}), path, key)
    vfile = data.get("vehicle_file", "vehicle.toml")
    if not isinstance(vfile, str):
        raise ConfigError(f"{where(path, 'vehicle_file')}: expected a file name")
    vpath = (path.parent / vfile).resolve()
    if not vpath.is_file():
        raise ConfigError(f"{where(path, 'vehicle_file')}: {vpath} not found (vehicle_file is "
                          f"relative to {path.parent.resolve()}; the bundled one is {CONFIG_DIR / 'vehicle.toml'})")
    vdata = load_toml(vpath)
    for k in vdata:
        if k != "vehicle":
            raise ConfigError(f"{where(vpath, k)}: unknown table{suggest(k, ['vehicle'])}")
    vehicle = build_dataclass(VehicleParams, vdata.get("vehicle", {}), vpath, "vehicle")
    # sim.toml's own [vehicle] keys replace the vehicle file's: the truth, whatever the
    # companion is told (its --vehicle)
    kwargs["vehicle"] = build_dataclass(VehicleParams, data.get("vehicle", {}), path, "vehicle", base=vehicle)
    kwargs["rates"] = _load_rates(data.get("rates", {}), path)
    autopilot = data.get("autopilot", "px4")
    if autopilot not in AUTOPILOTS:
        raise ConfigError(f"{where(path, 'autopilot')}: unknown autopilot {autopilot!r}{suggest(str(autopilot), AUTOPILOTS)}")
    cfg = SimConfig(path=path, autopilot=autopilot, **kwargs)
    _check_ranges(cfg, path)
    return cfg


# Settings with no MAVLink parameter whose only meaningful values are > 0.
_POSITIVE = ("timing.status_interval_s", "failsafe.offboard_entry_fresh_s", "flight.takeoff_accept_m",
             "limits.pos_max_m", "limits.vel_max_m_s", "limits.acc_max_m_s2", "limits.quat_norm_tol",
             "battery.capacity_mah", "battery.cell_full_v", "battery.cell_empty_v",
             "battery.full_thrust_current_a")


def _check_ranges(cfg: SimConfig, path) -> None:
    """Every setting served as a parameter lies in its parameter's range (what PARAM_SET would
    accept), so the file cannot start the vehicle with a value it would refuse at run time."""
    for d in PX4_PARAM_DEFS + ARDUPILOT_PARAM_DEFS:
        section, _, name = d.source.partition(".")
        if d.source == "derived" or section in ("vehicle", "gains"):  # checked by their dataclasses
            continue
        v = getattr(getattr(cfg, section), name)
        if not (d.lo <= v <= d.hi):
            raise ConfigError(f"{where(path, d.source)}: {v!r} is outside [{d.lo:g}, {d.hi:g}] {d.unit} "
                              f"(the vehicle's parameter {d.name}: {d.doc})")
    for dotted in _POSITIVE:
        section, name = dotted.split(".")
        v = getattr(getattr(cfg, section), name)
        if not (v > 0):
            raise ConfigError(f"{where(path, dotted)}: must be > 0, not {v!r}")
    if cfg.battery.cell_empty_v >= cfg.battery.cell_full_v:
        raise ConfigError(f"{where(path, 'battery.cell_empty_v')}: must be below cell_full_v "
                          f"({cfg.battery.cell_full_v:g} V)")


def _load_rates(table: dict, path) -> dict:
    if not isinstance(table, dict):
        raise ConfigError(f"{where(path, 'rates')} must be a table of links")
    out = {}
    for link in LINK_NAMES:
        out[link] = {}
    for link, rates in table.items():
        if link not in LINK_NAMES:
            raise ConfigError(f"{where(path, 'rates.' + link)}: unknown link{suggest(link, LINK_NAMES)}")
        if not isinstance(rates, dict):
            raise ConfigError(f"{where(path, 'rates.' + link)} must be a table of message = Hz")
        for name, hz in rates.items():
            dotted = f"rates.{link}.{name}"
            if name not in STREAM_NAMES:
                raise ConfigError(f"{where(path, dotted)}: not a message the vehicle streams{suggest(name, STREAM_NAMES)}")
            if isinstance(hz, bool) or not isinstance(hz, (int, float)) or not (0.0 <= hz <= CONTROL_RATE_HZ):
                raise ConfigError(f"{where(path, dotted)}: rate must be a number of Hz in [0, {CONTROL_RATE_HZ:.0f}] (0: off), got {hz!r}")
            out[link][name] = float(hz)
    return out


# --------------------------------------------------------------------------- parameters

def initial_param_values(cfg: SimConfig, defs: tuple[ParamDef, ...] = PX4_PARAM_DEFS) -> dict[str, float]:
    out = {}
    for d in defs:
        if d.source == "derived":  # the hover thrust, as the autopilot believes it
            v = (cfg.vehicle.mass_kg * cfg.vehicle.g_m_s2 / cfg.vehicle.thrust_max_n
                 * (1.0 + cfg.imperfections.hover_param_error))
        else:
            section, name = d.source.split(".")
            v = getattr(getattr(cfg, section), name)
        out[d.name] = float(v)
    return out


def gains_from_params(values: dict[str, float]) -> InnerGains:
    return InnerGains(**{f.name: values[f.name.upper()] for f in dataclasses.fields(InnerGains)})
