"""The two faces the bundled vehicle shows on MAVLink: PX4 (v1.14) and ArduCopter (4.2 and newer).

The physics, the inner loops and the autopilot's machinery are the same for both; everything
a MAVLink client can tell apart lives here, as one object per personality:

- identity: HEARTBEAT autopilot and base_mode flags, AUTOPILOT_VERSION;
- modes: which internal `Mode`s exist, their names and custom_mode numbers, how SET_MODE and
  MAV_CMD_DO_SET_MODE name them, the boot mode, and the table of legal transitions
  (`transitions`: (mode, event) -> mode, the only place a mode changes);
- arming: the force magic numbers, the refusal result and the wording of refusal texts;
- setpoints: in which modes each setpoint message is accepted, and what SET_ATTITUDE_TARGET's
  thrust field means (`thrust_meaning`);
- parameters: the table served over the PARAM protocol (`param_defs`) and, for every
  quantity the autopilot needs, which parameter holds it and in which unit (`quantity`).

Sources (read, not copied): PX4 px4_custom_mode.h, commander and mc_pos_control; ArduCopter
mode.h (mode numbers), GCS_Mavlink.cpp handle_message_set_attitude_target (thrust -> climb
rate through WPNAV_SPEED_UP/DN unless GUID_OPTIONS bit 3), mode_guided.cpp angle_control_run
(GUID_TIMEOUT: level, zero climb rate), GCS_Common.cpp (SET_MODE is acknowledged with
COMMAND_ACK command = 11; arming forced by param2 = 2989, disarming by 21196).

Internal modes that have no number of their own show the number of the mode they belong to:
ArduPilot's GUIDED takeoff is `Mode.TAKEOFF` shown as GUIDED (4), the final descent of its
RTL is `Mode.RTL_LAND` shown as RTL (6).
"""
from __future__ import annotations

from .ardupilot import (ARDUCOPTER_MODES, GUID_OPTIONS_THRUST_AS_THRUST, LAND_DETECTOR_TRIGGER_S,  # noqa: F401
                        THR_DZ, ArduPilotPersonality, sqrt_controller)
from .base import REQUEST_EVENT, Event, Mode, ModeRefusal, Personality  # noqa: F401
from .px4 import PX4Personality  # noqa: F401

PX4 = PX4Personality()
ARDUPILOT = ArduPilotPersonality()
PERSONALITIES = {p.name: p for p in (PX4, ARDUPILOT)}


def personality(name: str) -> Personality:
    try:
        return PERSONALITIES[name]
    except KeyError:
        raise ValueError(f"unknown autopilot {name!r}; valid: {', '.join(PERSONALITIES)}") from None
