"""How a flight ended, and the process exit status that says so (`quadlink fly --help`)."""
from __future__ import annotations

import enum


class Outcome(enum.Enum):
    """How a flight ended, and the process exit status that says so."""

    COMPLETED = (0, "completed: flew the trajectory, held, landed and disarmed")
    NOT_CONFIGURED = (2, "usage or configuration error (for the autopilot: the parameter to set is "
                         "named): nothing was flown")
    LINK_LOST = (4, "aborted: telemetry lost; the autopilot's own failsafe has the vehicle")
    REFUSED = (5, "refused by the autopilot")
    TOOK_OVER = (6, "the autopilot left offboard by itself (failsafe or pilot): it has the vehicle")
    ABORTED = (7, "aborted by the companion (preflight failed, timeout or controller fault); landed")
    INTERRUPTED_UNCONFIRMED = (8, "interrupted twice: left before the landing was confirmed; the autopilot is landing")
    INTERRUPTED = (130, "interrupted (Ctrl-C): handed to hold and landed")

    @property
    def exit_code(self) -> int:
        return self.value[0]

    @property
    def meaning(self) -> str:
        return self.value[1]


# Process exit codes that do not come from a flight's outcome.
EXIT_INTERNAL_ERROR = 1
EXIT_USAGE = 2
EXIT_CONNECT_FAILED = 3

EXIT_CODES = {0: Outcome.COMPLETED.meaning, EXIT_INTERNAL_ERROR: "internal error (a bug: please report the traceback)",
              EXIT_USAGE: "usage or configuration error: nothing was flown",
              EXIT_CONNECT_FAILED: "could not connect: nothing listening, wrong port, or no autopilot heartbeat",
              **{o.exit_code: o.meaning for o in Outcome if o is not Outcome.COMPLETED}}
