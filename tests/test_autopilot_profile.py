"""Both autopilot profiles implement the AutopilotProfile protocol (quadlink.companion.profiles),
member for member, so the mission can ask either for any quirk."""
from __future__ import annotations

import inspect
import typing

import pytest

from quadlink.companion.profiles import ARDUPILOT, PX4, AutopilotProfile

MEMBERS = sorted(set(typing.get_type_hints(AutopilotProfile)) |
                 {n for n, v in vars(AutopilotProfile).items() if inspect.isfunction(v) and not n.startswith("_")})


@pytest.mark.parametrize("profile", [PX4, ARDUPILOT], ids=["PX4", "ArduPilot"])
def test_profile_has_every_member_of_the_protocol(profile):
    missing = [m for m in MEMBERS if not hasattr(profile, m)]
    assert not missing, f"{profile.name} lacks {missing}"
    assert len(MEMBERS) > 25
    assert 0.0 < profile.stale_heartbeat_s < 1.0
