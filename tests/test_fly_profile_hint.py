"""`quadlink fly` against a real autopilot with no vehicle profile says once, in one line, that
it flies the paper's vehicle model and how to identify this one (issue 22); with a profile, on
the bundled vehicle (it serves QL_* parameters: its model is the truth) and in identification
itself (it reads the rate limits) it says nothing, nor under position setpoints (the autopilot's
own controller flies: no model is used)."""
from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import pytest

from quadlink.companion.messages import Target
from quadlink.companion.profiles import ARDUPILOT, PX4
from quadlink.companion.setpoints import setup_loop

from test_fly_support import fly_config

SERVED = {"ArduPilot": {"MOT_THST_HOVER": 0.39, "GUID_TIMEOUT": 3.0, "ATC_ANGLE_BOOST": 1.0,
                        "ATC_RATE_R_MAX": 0.0},
          "PX4": {"MPC_THR_HOVER": 0.5, "COM_OF_LOSS_T": 1.0}}


class _Mission:
    """What setup_loop reads of a mission: the profile and what the autopilot served."""

    def __init__(self, profile, extra=None):
        self.profile = profile
        self.served = {**SERVED[profile.name], **(extra or {})}
        self.params = {k: SimpleNamespace(value=v, source="autopilot") for k, v in self.served.items()}
        self.vehicle = Target()
        self.cfg = SimpleNamespace(hover_thrust_fallback=0.25)

    def param(self, name):
        return self.served.get(name)


def _hints(mission, cfg):
    said = []
    setup_loop(mission, cfg, lambda text, level="info": said.append((level, text)), lambda: 0)
    return [(level, text) for level, text in said if "no vehicle profile" in text]


@pytest.mark.parametrize("profile", [ARDUPILOT, PX4], ids=lambda p: p.name)
def test_a_real_autopilot_without_a_profile_gets_the_one_line_hint(profile, tmp_path):
    cfg = fly_config(0, tmp_path)
    hints = _hints(_Mission(profile), cfg)
    assert len(hints) == 1 and hints[0][0] == "warn", hints
    text = hints[0][1]
    assert "\n" not in text and "the paper's vehicle model" in text and profile.name in text
    assert "quadlink identify --connect URL --out FILE.toml" in text and "--profile FILE.toml" in text


@pytest.mark.parametrize("profile", [ARDUPILOT, PX4], ids=lambda p: p.name)
def test_no_hint_with_a_profile_on_the_bundled_vehicle_or_while_identifying(profile, tmp_path):
    cfg = fly_config(0, tmp_path)
    assert _hints(_Mission(profile), dataclasses.replace(cfg, profile_autopilot=profile.name)) == []
    assert _hints(_Mission(profile, {"QL_MASS_KG": 0.486}), cfg) == []
    assert _hints(_Mission(profile), dataclasses.replace(cfg, read_rate_limits=True)) == []


@pytest.mark.parametrize("profile", [ARDUPILOT, PX4], ids=lambda p: p.name)
def test_no_hint_under_position_setpoints_where_no_model_is_flown(profile, tmp_path):
    cfg = fly_config(0, tmp_path)
    pos = dataclasses.replace(cfg, mission=dataclasses.replace(cfg.mission, setpoint="position"))
    assert _hints(_Mission(profile), pos) == []
