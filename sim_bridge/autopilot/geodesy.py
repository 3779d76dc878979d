"""Local NED <-> latitude/longitude around home, as PX4's MapProjection (azimuthal
equidistant, spherical Earth): the projection lives in quadlink.base.frames, the one conversion
module, so that the vehicle's encoding and the companion's decoding of a position are one."""
from __future__ import annotations

from quadlink.base.frames import EARTH_RADIUS_M, global_to_local, local_to_global

__all__ = ["EARTH_RADIUS_M", "global_to_local", "local_to_global"]
