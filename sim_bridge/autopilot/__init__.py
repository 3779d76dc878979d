"""The bundled vehicle's MAVLink face: a sans-I/O autopilot, PX4-like or ArduCopter-like
(`cfg.autopilot`, sim_bridge/personality/).

Fed decoded pymavlink messages (`handle(msg, link, now, state)`) and the passage of time
(`tick(now, state)` at the control rate, `telemetry(now, state)`), it returns what to send
(`drain()`: (link, message) pairs, link None = every link) and what the inner loops must
track (`tick` returns an inner.*Demand, or None: motors off). No sockets, no clock: `now` is
the simulation time in seconds, so timeouts are tested with a fake clock.

Split as PX4 splits its autopilot, one module per job:

- `core.Autopilot`: the glue; routes messages and time to the collaborators below;
- `commander.Commander`: arming, modes (the personality's transition table) and failsafes;
- `navigator.Navigator`: hold, takeoff, land, RTL and goto lines (what AUTO modes fly);
- `setpoints.Setpoints`: offboard / GUIDED setpoint validation and acceptance;
- `param_server.ParamServer`: the PARAM protocol over the personality's table;
- `telemetry.Telemetry`: per-link stream scheduling and message encoding;
- `estimator.Estimator`: readiness after boot and the local origin (sim.toml [estimator]);
- `battery.Battery`, `geodesy` (PX4's map projection), `common` (state, outbox, errors).

PX4 personality (v1.14): HEARTBEAT custom_mode = main << 16 | sub << 24 (px4_custom_mode.h);
AUTO.LOITER (Hold) is the vehicle's own position hold, AUTO.TAKEOFF climbs to MIS_TAKEOFF_ALT
and then holds, AUTO.LAND descends at MPC_LAND_SPEED, AUTO.RTL climbs to RTL_RETURN_ALT, flies
home and lands, OFFBOARD tracks the latest setpoint and needs a fresh one to be entered (PX4:
"a stream at > 2 Hz"); setpoints are accepted in every mode.

ArduPilot personality (ArduCopter 4.2+): custom_mode = the Copter mode number; boots in
STABILIZE (no RC: idle on the ground, not enterable in flight), GUIDED holds its position until
a GUIDED setpoint arrives and then tracks it (NAV_TAKEOFF only in GUIDED, armed: climbs at
WPNAV_SPEED_UP to param7 above home), GUIDED_NOGPS tracks SET_ATTITUDE_TARGET only, LOITER
holds, RTL climbs to RTL_ALT, returns and lands, LAND descends at LAND_SPEED and disarms on
touchdown. SET_ATTITUDE_TARGET's thrust is a climb rate unless GUID_OPTIONS has bit 3; after
GUID_TIMEOUT without setpoints the vehicle levels and holds its altitude (still GUIDED).
Setpoints in other modes are rejected with a reason.

Frames: MAVLink is NED/FRD; the state and the demands are NWU/FLU (the model's frames).
Every conversion goes through quadlink.base.frames.
"""
from __future__ import annotations

from ..personality import PX4, REQUEST_EVENT, Event, Mode, ModeRefusal, Personality, personality  # noqa: F401
from .common import (ACCEPTED, DENIED, FAILED, SETPOINT_MSG_TYPES, SEV_CRITICAL, SEV_INFO,  # noqa: F401
                     SEV_NOTICE, SEV_WARNING, TEMP_REJECTED, UNSUPPORTED, AutopilotStats,
                     IllegalTransition, NedView, SetpointRejected, VehicleState)
from .core import SUPPORTED_COMMANDS, Autopilot  # noqa: F401
from .geodesy import EARTH_RADIUS_M, global_to_local, local_to_global  # noqa: F401
from .navigator import Ramp, braking_point  # noqa: F401

_NedView = NedView  # the name the white-box tests use
TRANSITIONS = PX4.transitions


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4's HEARTBEAT custom_mode (px4_custom_mode.h): main mode in bits 16-23, sub in 24-31."""
    return (main << 16) | (sub << 24)
