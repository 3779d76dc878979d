"""What a truth log gives the scorer: the true position over the autopilot's boot clock, from
the truth's own origin, and where the estimate's origin was (so the constant offset between
the two frames can be removed)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from quadlink.base.config import ConfigError


class TruthLogError(ConfigError):
    """A truth log that cannot be scored against; the message names the problem and the fix
    (a ConfigError: the command line exits 2 with it)."""


@dataclass
class TruthTrack:
    """t_s: boot-clock stamps [s], increasing; pos_ned_m: (n, 3) true position [m] NED from
    `truth_origin`; truth_origin / estimate_origin: (lat deg, lon deg, alt m AMSL) or None;
    estimate_origins: every (boot stamp [s], origin) the log holds, oldest first."""

    source: str                     # e.g. "PX4 ULog vehicle_local_position_groundtruth"
    path: str
    t_s: np.ndarray
    pos_ned_m: np.ndarray
    truth_origin: tuple | None = None
    estimate_origins: list = field(default_factory=list)
    autopilot: str | None = None    # what the log says it is (name, version)

    def __post_init__(self):
        self.t_s = np.asarray(self.t_s, dtype=float)
        self.pos_ned_m = np.asarray(self.pos_ned_m, dtype=float).reshape(-1, 3)
        keep = np.isfinite(self.t_s) & np.all(np.isfinite(self.pos_ned_m), axis=1)
        self.t_s, self.pos_ned_m = self.t_s[keep], self.pos_ned_m[keep]
        order = np.argsort(self.t_s, kind="stable")
        self.t_s, self.pos_ned_m = self.t_s[order], self.pos_ned_m[order]
        # a sample logged twice at one stamp: keep the first
        first = np.concatenate(([True], np.diff(self.t_s) > 0)) if len(self.t_s) else np.zeros(0, bool)
        self.t_s, self.pos_ned_m = self.t_s[first], self.pos_ned_m[first]
        if len(self.t_s) < 2:
            raise TruthLogError(f"{self.path}: {self.source} has {len(self.t_s)} usable sample(s): "
                                f"score needs the log of a flight on a simulator that logs its truth")

    def estimate_origin_at(self, t_s: float):
        """The estimate's origin in effect at boot stamp `t_s` (the first one if none yet)."""
        if not self.estimate_origins:
            return None
        now = [o for ts, o in self.estimate_origins if ts <= t_s]
        return now[-1] if now else self.estimate_origins[0][1]
