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


def _setup(params: dict, **cfg_kw) -> list[str]:
    from quadlink.base.trajectories import Hover
    from quadlink.companion.flyconfig import CompensationConfig, FlyConfig
    from quadlink.companion.mission import Mission, MissionConfig, ParamValue
    from quadlink.companion.setpoints import setup_loop
    from quadlink.offline.scenarios import load_vehicle, model_from_vehicle
    ms = Mission(PX4, MissionConfig())
    for k, v in params.items():
        ms.params[k] = ParamValue(v, "autopilot")
    said = []
    comp = CompensationConfig(**cfg_kw.pop("compensation", {}))
    cfg = FlyConfig(trajectory=Hover(), trajectory_name="hover", model=model_from_vehicle(load_vehicle()),
                    compensation=comp, **cfg_kw)
    setup_loop(ms, cfg, lambda text, level="info": said.append(text), lambda: 0)
    return said


def test_a_real_autopilot_without_a_profile_is_told_once_how_to_identify():
    """No QL_* parameters (not the bundled vehicle) and no profile: one line naming the paper's
    model and `quadlink identify`; with a profile, or on the bundled vehicle, none."""
    real = {"MPC_THR_HOVER": 0.3, "COM_OF_LOSS_T": 1.0}
    hint = [t for t in _setup(real) if "quadlink identify" in t]
    assert len(hint) == 1 and "paper's vehicle model" in hint[0], hint
    assert not [t for t in _setup(real, profile_autopilot="PX4", compensation=dict(hover_thrust=0.3))
                if "quadlink identify" in t]
    assert not [t for t in _setup({**real, "QL_MASS_KG": 0.486}) if "quadlink identify" in t]
    # and the profile's hover thrust is the one believed
    assert any("hover thrust 0.2800 (MPC_THR_HOVER, from profile)" in t
               for t in _setup(real, profile_autopilot="PX4", compensation=dict(hover_thrust=0.28)))
