"""The Autopilot: the glue that owns the collaborators and routes messages and time to them
(PX4's module layout in one process: commander, navigator, offboard input, parameters,
telemetry streams; they share the vehicle state, the parameters and the outbox as PX4
modules share uORB topics).

`handle(msg, link, now, state)` takes one decoded message, `tick(now, state)` runs the mode
logic and failsafes at the control rate and returns the inner loops' demand (None: motors
off), `telemetry(now, state)` queues what is due, `drain()` returns what to send.
"""
from __future__ import annotations

from .battery import Battery
from .commander import Commander
from .common import NAN, SEV_INFO, UNSUPPORTED, AutopilotStats, Outbox, VehicleState, mavlink
from .estimator import Estimator
from .navigator import Navigator
from .param_server import ParamServer
from .setpoints import Setpoints
from .telemetry import Telemetry
from ..personality import Mode, Personality, personality
from ..vehicle_config import SimConfig, flight_sw_version, parse_version


class Autopilot:
    """PX4-like or ArduCopter-like autopilot (cfg.autopilot); see the package docstring. One
    instance per vehicle (all links)."""

    def __init__(self, cfg: SimConfig, unix_time_at_start_s: float = 0.0):
        self.cfg = cfg
        self.pers: Personality = personality(cfg.autopilot)
        self.sysid = cfg.identity.system_id
        self.compid = cfg.identity.component_id
        self.unix_t0 = unix_time_at_start_s
        self.thrust_max_n = cfg.vehicle.thrust_max_n
        self.version = parse_version(getattr(cfg.identity, self.pers.version_key))
        self.flight_sw_version = flight_sw_version(self.version)
        self.stats = AutopilotStats()
        self.out = Outbox(self.stats)
        self.param_server = ParamServer(cfg, self.pers, self.out)
        self.params = self.param_server.values
        self.param_defs = self.param_server.defs
        self.param_by_name = self.param_server.by_name
        self.q = self.param_server.q
        self.battery = Battery(cfg.battery)
        self.state = VehicleState.at_rest()
        self.sample = None   # what the telemetry last described, when it lags (SimVehicle)
        self.truth_x = None  # the physics' true state at the last telemetry (ground truth)
        self.estimator = Estimator(self)
        self.commander = Commander(self)
        self.navigator = Navigator(self)
        self.setpoints = Setpoints(self)
        self.telemetry_scheduler = Telemetry(self)
        c, n, t = self.commander, self.navigator, self.telemetry_scheduler
        self._commands = {
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM: c.cmd_arm_disarm,
            mavlink.MAV_CMD_DO_SET_MODE: c.cmd_set_mode,
            mavlink.MAV_CMD_NAV_TAKEOFF: c.cmd_takeoff,
            mavlink.MAV_CMD_NAV_LAND: c.cmd_land,
            mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: c.cmd_rtl,
            mavlink.MAV_CMD_DO_REPOSITION: n.cmd_reposition,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: t.cmd_set_message_interval,
            mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: t.cmd_get_message_interval,
            mavlink.MAV_CMD_REQUEST_MESSAGE: t.cmd_request_message,
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: t.cmd_request_autopilot_version,
            mavlink.MAV_CMD_GET_HOME_POSITION: t.cmd_get_home,
            mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: c.cmd_reboot,
        }
        self._boot()

    # ------------------------------------------------------------------ state

    def _boot(self) -> None:
        self.commander.reset()
        self.navigator.reset()
        self.setpoints.reset()
        self.battery.reset()
        self.estimator.reset()
        self._last_tick = None
        self.state = VehicleState.at_rest()
        self.sample = self.truth_x = None

    def reboot(self) -> None:
        """Back to power-on: parameters are kept (PX4 stores them), stream rates return to
        their defaults (SET_MESSAGE_INTERVAL is not persistent); the caller restarts the
        clock at 0."""
        self._boot()
        self.telemetry_scheduler.reset_streams()

    # The commander's state, read by the glue and the tests
    mode = property(lambda self: self.commander.mode)
    armed = property(lambda self: self.commander.armed)
    failsafe = property(lambda self: self.commander.failsafe)
    reboot_requested = property(lambda self: self.commander.reboot_requested)
    custom_mode = property(lambda self: self.commander.custom_mode)
    mode_name = property(lambda self: self.commander.mode_name)
    gains = property(lambda self: self.param_server.gains)
    gains_version = property(lambda self: self.param_server.gains_version)
    lockstep_steps = property(lambda self: self.param_server.lockstep_steps,
                              doc="1 kHz physics steps per received setpoint in lockstep.")
    # Internals the white-box tests look at
    _offboard_demand = property(lambda self: self.setpoints.demand)
    _last_sp_t = property(lambda self: self.setpoints.last_t_s)
    _target = property(lambda self: self.navigator.target)
    _target_yaw = property(lambda self: self.navigator.target_yaw)
    _takeoff_alt_up = property(lambda self: self.navigator.takeoff_alt_up)
    _streams = property(lambda self: self.telemetry_scheduler.streams)

    def fire(self, event):
        return self.commander.fire(event)

    def can(self, event) -> bool:
        return self.commander.can(event)

    def arming_refusal(self, now: float, force: bool = False) -> str | None:
        return self.commander.arming_refusal(now, force)

    def mode_refusal(self, want: Mode, now: float) -> str | None:
        return self.commander.mode_refusal(want, now)

    def request_mode(self, want: Mode, now: float, takeoff_alt_up: float = NAN) -> None:
        self.commander.request_mode(want, now, takeoff_alt_up)

    def pilot_climb_m_s(self) -> float:
        """What the pilot's throttle stick ([ardupilot] rc_throttle) asks of LOITER / ALT_HOLD."""
        return self.pers.pilot_climb_m_s(self.cfg.ardupilot.rc_throttle, self.params)

    def battery_remaining(self) -> float:
        return self.battery.remaining()

    def stream_rate_hz(self, link: str, name: str) -> float:
        return self.telemetry_scheduler.rate_hz(link, name)

    def _encode(self, name: str, now: float, ned):
        return self.telemetry_scheduler.encode(name, now, ned)

    def drain(self) -> list:
        return self.out.drain()

    def statustext(self, severity: int, text: str) -> None:
        self.out.statustext(severity, text)

    def _for_us(self, target_system: int, target_component: int | None = None) -> bool:
        if target_system not in (0, self.sysid) or not (
                target_component is None or target_component in (0, self.compid)):
            self.stats.not_for_us += 1
            return False
        return True

    # ------------------------------------------------------------------ inputs

    def handle(self, msg, link: str, now: float, state: VehicleState) -> None:
        """One decoded message from `link`."""
        self.state = state
        kind = msg.get_type()
        h = _HANDLERS.get(kind)
        if h is None:
            self.stats.ignored_messages += 1
            return
        h(self, msg, link, now)

    def _on_heartbeat(self, msg, link, now):
        pass  # peers are tracked by the transport ("reply to whoever spoke last")

    def _on_timesync(self, msg, link, now):
        if msg.tc1 == 0:
            self.out.send(mavlink.MAVLink_timesync_message(int(now * 1e9), msg.ts1), link)

    def _on_command_long(self, msg, link, now):
        if self._for_us(msg.target_system, msg.target_component):
            self._command(msg, link, now, msg.command,
                          (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7),
                          None)

    def _on_command_int(self, msg, link, now):
        if self._for_us(msg.target_system, msg.target_component):
            self._command(msg, link, now, msg.command,
                          (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z), msg.frame)

    def _on_set_mode(self, msg, link, now):
        if self._for_us(msg.target_system):
            self.commander.on_set_mode_message(msg, link, now)

    def _on_mission_request_list(self, msg, link, now):
        if self._for_us(msg.target_system, msg.target_component):
            # No mission support: an empty plan, so ground stations finish their download.
            self.out.send(mavlink.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                                                0, msg.mission_type), link)

    def _on_param_request_list(self, msg, link, now):
        if self._for_us(msg.target_system, msg.target_component):
            self.param_server.on_request_list(msg, link)

    def _on_param_request_read(self, msg, link, now):
        if self._for_us(msg.target_system, msg.target_component):
            self.param_server.on_request_read(msg, link)

    def _on_param_set(self, msg, link, now):
        if self._for_us(msg.target_system, msg.target_component):
            self.param_server.on_set(msg, link)

    def _on_setpoint(self, msg, link, now):
        if self._for_us(msg.target_system, msg.target_component):
            self.setpoints.handle(now, msg)

    def _command(self, msg, link, now, cmd, p, frame):
        self.stats.commands += 1
        h = self._commands.get(cmd)
        if h is None:
            self.stats.commands_unsupported += 1
            name = mavlink.enums["MAV_CMD"][cmd].name if cmd in mavlink.enums["MAV_CMD"] else str(cmd)
            self.out.ack(msg, link, cmd, UNSUPPORTED)
            self.out.statustext(SEV_INFO, f"Command {name} ({cmd}) unsupported")
            return
        h(msg, link, now, p, frame)

    # ------------------------------------------------------------------ time

    def tick(self, now: float, state: VehicleState):
        """Mode logic and failsafes at the control rate. Returns the demand for the inner
        loops, or None when the motors must be off."""
        dt = 0.0 if self._last_tick is None else max(0.0, now - self._last_tick)
        self._last_tick = now
        self.state = state
        self.battery.update(dt, self.commander.armed, state.thrust_norm)
        self.estimator.tick(now, self.commander.armed)
        if self.setpoints.delay_s > 0.0:
            self.setpoints.release(now)
        if not self.commander.tick(now, state):
            return None
        return self.navigator.demand(now, state)

    def telemetry(self, now: float, state: VehicleState, force_link: str | None = None,
                  force=(), sample: VehicleState | None = None, truth_x: tuple | None = None) -> None:
        """Queue every stream message due at `now` on every link (at most one of each per
        call), plus the `force`d ones on `force_link` (lockstep's ATTITUDE and LOCAL_POSITION_NED).
        `sample`: the state the telemetry describes when it lags (None: `state`); `truth_x`:
        the physics' true 12-state, for the ground-truth stream (None: `state`'s)."""
        self.state = state
        self.sample, self.truth_x = sample, truth_x
        self.telemetry_scheduler.due(now, state, force_link, force, sample, truth_x)

    # ------------------------------------------------------------------ introspection

    def status_line(self) -> str:
        s = self.state
        x = s.x
        arm = "ARMED" if self.armed else "disarmed"
        fs = " FAILSAFE" if self.failsafe else ""
        crash = f" CRASHED({s.crash_reason})" if s.crash_reason else ""
        return (f"t={s.t_s:8.2f}s {self.mode_name:<12} {arm}{fs}{crash} "
                f"pos_ned=({x[0]:+.2f},{-x[1]:+.2f},{-x[2]:+.2f}) m "
                f"sp ok/rej={self.stats.setpoints_accepted}/{self.stats.setpoints_rejected}")


_HANDLERS = {
    "HEARTBEAT": Autopilot._on_heartbeat,
    "TIMESYNC": Autopilot._on_timesync,
    "COMMAND_LONG": Autopilot._on_command_long,
    "COMMAND_INT": Autopilot._on_command_int,
    "SET_MODE": Autopilot._on_set_mode,
    "MISSION_REQUEST_LIST": Autopilot._on_mission_request_list,
    "PARAM_REQUEST_LIST": Autopilot._on_param_request_list,
    "PARAM_REQUEST_READ": Autopilot._on_param_request_read,
    "PARAM_SET": Autopilot._on_param_set,
    "SET_ATTITUDE_TARGET": Autopilot._on_setpoint,
    "SET_POSITION_TARGET_LOCAL_NED": Autopilot._on_setpoint,
    "SET_ACTUATOR_CONTROL_TARGET": Autopilot._on_setpoint,
}
SUPPORTED_COMMANDS = frozenset({
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_NAV_TAKEOFF,
    mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mavlink.MAV_CMD_DO_REPOSITION,
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL,
    mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
    mavlink.MAV_CMD_GET_HOME_POSITION, mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN})
