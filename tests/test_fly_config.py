"""`quadlink fly`'s one nested configuration (quadlink.companion.flyconfig, docs/companion.md):
each value's one default in a dataclass, then a profile, a --config file and the flags given,
each replacing only what it names, all checked by the dataclasses (a flag's error names the
flag, a file's its line and key)."""
from __future__ import annotations

import argparse
import dataclasses
import math

import pytest

from quadlink.base.config import ConfigError
from quadlink.cli import fly
from quadlink.companion import flyconfig as fc
from quadlink.companion.missionconfig import MissionConfig


def parser():
    p = argparse.ArgumentParser()
    sub = p.add_subparsers()
    fly.add_parser(sub)
    return p, sub.choices["fly"]


def build(tmp_path, *argv, log="log"):
    p, _ = parser()
    return fly.build_config(p.parse_args(["fly", *argv, "--log", str(tmp_path / log)]))


def leaves(cfg) -> dict:
    """Every value a flight is configured with: the sections' and the model's, by dotted key."""
    out = {f"{name}.{f.name}": getattr(getattr(cfg, name), f.name)
           for name in fc.SECTIONS for f in dataclasses.fields(getattr(cfg, name))}
    out.update({f"model.{f.name}": getattr(cfg.model, f.name) for f in dataclasses.fields(cfg.model)})
    out.update(steady_from_s=cfg.steady_from_s, profile_autopilot=cfg.profile_autopilot)
    return out


def changed(a: dict, b: dict) -> set:
    """The keys whose values differ (NaN, the mission's "the model's" fallback, equals NaN)."""
    def same(x, y):
        return x == y or (isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y))
    return {k for k in a if not same(a[k], b[k])}


def test_the_arducopter_profile_flies_with_the_values_the_flat_config_gave(tmp_path):
    """`fly --profile configs/profiles/arducopter-sitl.toml`: the values printed by the flat
    FlyConfig's build_config (main at aa2da5a, before the nesting), one by one."""
    from quadlink.ident.profile import load_profile
    cfg = build(tmp_path, "--profile", "arducopter-sitl")
    old = {"link.url": "udpin:0.0.0.0:14540", "law.controller": "absmc-ext", "mission.setpoint": "rates",
           "mission.rate_hz": 100.0, "mission.duration_s": 30.0, "steady_from_s": 10.0,
           "mission.takeoff_alt_m": 2.0, "mission.hold_s": 2.0, "link.connect_timeout_s": 5.0,
           "mission.preflight_timeout_s": 90.0, "mission.want_lockstep": True,
           "mission.allow_param_write": False, "mission.offboard_loss_s": 1.0, "mission.stale_periods": 4.0,
           "mission.max_error_m": 5.0, "log.truth": "auto", "compensation.hover_thrust": 0.36586,
           "compensation.rate_limit_rad_s": 0.0,  # the flat config's None: the fallback
           "compensation.rate_limit_fallback_rad_s": math.radians(220.0), "profile_autopilot": "ArduPilot",
           "compensation.velocity_from_position_s": 1.0, "compensation.track_integral_per_s": 0.0,
           "law.switch": "", "law.gains": "", "predict.extra_s": 0.002, "predict.rate_tau_s": 0.0235,
           "predict.position_extra_s": 0.0, "predict.enabled": True, "predict.window_s": 2.0,
           "predict.step_s": 0.005, "predict.timesync_hz": 10.0, "predict.rtt_window_s": 10.0,
           "hover_learn.enabled": False, "model.rotor_limits": False, "model.mass_kg": 0.486,
           "model.kfx_n_s_m": 0.1299603043550141, "model.kfy_n_s_m": 0.12983168308374535,
           "model.kfz_n_s_m": 0.13080584500218218}
    got = leaves(cfg)
    assert {k: got[k] for k in old} == old
    # the flat config's predict.max_horizon_s was 0.102: the dead time told plus 0.1, the cap
    # predicted_state now takes as max_horizon_s + extra_s
    assert cfg.predict.max_horizon_s + cfg.predict.extra_s == pytest.approx(0.102)
    assert cfg.mission.hover_thrust_fallback != cfg.mission.hover_thrust_fallback  # NaN: the model's m g / F_max
    # and the law is the profile's: absmc-ext with its [gains.absmc-ext] (the shipped ones if none)
    assert type(cfg.controller_obj).__name__ == "ABSMCExt"
    assert cfg.controller_obj.gains == load_profile("arducopter-sitl").law_gains("absmc-ext")


@pytest.mark.parametrize("argv, key, value", [
    (("--rate-loop-tau", "0.03"), "predict.rate_tau_s", 0.03),
    (("--takeoff-alt", "3"), "mission.takeoff_alt_m", 3.0),
    (("--velocity-from-position", "0"), "compensation.velocity_from_position_s", 0.0),
    (("--allow-param-write",), "mission.allow_param_write", True),
])
def test_one_flag_over_a_profile_replaces_exactly_its_one_value(argv, key, value, tmp_path):
    base = leaves(build(tmp_path, "--profile", "arducopter-sitl"))
    got = leaves(build(tmp_path, "--profile", "arducopter-sitl", *argv))
    assert changed(base, got) == {key} and got[key] == value


def test_defaults_then_profile_then_config_file_then_flags(tmp_path):
    f = tmp_path / "fly.toml"
    f.write_text("[predict]\nrate_tau_s = 0.03\n\n[mission]\nhold_s = 3.0\ntakeoff_alt_m = 1.5\n")
    cfg = build(tmp_path, "--profile", "arducopter-sitl", "--config", str(f), "--hold", "4")
    assert cfg.predict.rate_tau_s == 0.03          # the file over the profile's 0.0235
    assert cfg.predict.extra_s == 0.002            # the profile's, the file leaves it
    assert cfg.mission.hold_s == 4.0               # the flag over the file
    assert cfg.mission.takeoff_alt_m == 1.5        # the file over the default
    assert cfg.mission.rate_hz == MissionConfig().rate_hz  # the default, nobody names it
    assert "defaults" in fly.EPILOG and "--profile FILE <- --config FILE <- the flags" in fly.EPILOG


def test_without_a_profile_the_defaults_are_the_dataclasses(tmp_path):
    cfg = build(tmp_path)
    ref = fc.FlyConfig(trajectory=None, trajectory_name="", model=cfg.model)
    assert changed(leaves(cfg), leaves(ref)) == {"log.dir"}  # the one given here


def test_every_config_flag_is_only_an_override_and_its_help_shows_the_dataclass_default(monkeypatch):
    _, p = parser()
    flags = p.get_default("config_flags")
    assert len(flags) >= 20
    for dest, (flag, section, key) in flags.items():
        assert p.get_default(dest) is None, flag  # not given: the merged config's value stands
        assert key in {f.name for f in dataclasses.fields(fc.SECTIONS[section])}, flag
    text = p.format_help()
    assert "setpoint rate, 10-500 Hz (default 100;" in text and "(default 2 m)" in text
    # read from the dataclass, not a literal of its own
    monkeypatch.setattr(fc, "section_default", lambda section, key: 123.5)
    assert "setpoint rate, 10-500 Hz (default 123.5;" in p.format_help()


def test_no_value_is_repeated_at_two_levels():
    """The sections' keys are not FlyConfig's own, and no two sections hold the same value (each
    may have its own on/off switch, `enabled`: predict.enabled, hover_learn.enabled)."""
    top = {f.name for f in dataclasses.fields(fc.FlyConfig)} - set(fc.SECTIONS)
    keys = {name: {f.name for f in dataclasses.fields(cls)} for name, cls in fc.SECTIONS.items()}
    for name, ks in keys.items():
        assert not top & ks, (name, top & ks)
        for other, ko in keys.items():
            assert other == name or ks & ko <= {"enabled"}, (name, other, ks & ko)


@pytest.mark.parametrize("text, match", [
    ("[mission]\nrate_hz = 100.0\nhold = 3.0\n", r"fly\.toml:3: key 'mission\.hold'.*did you mean 'hold_s'"),
    ("[mission]\nrate_hz = 'fast'\n", r"fly\.toml:2: key 'mission\.rate_hz'.*expected a number"),
    ("[predict]\nextra_s = nan\n", r"fly\.toml:2: key 'predict\.extra_s'.*finite"),
    ("[predict]\n\nextra_s = -0.01\n", r"fly\.toml:3: key 'predict\.extra_s'.*not a time in \[0, 0\.5\] s"),
    ("[mision]\nrate_hz = 100.0\n", r"fly\.toml:1: key 'mision'.*did you mean 'mission'"),
    ("[link]\nsigning_key = 'abc'\n", r"fly\.toml:2: key 'link\.signing_key'.*--signing-key FILE"),
    ("[mission]\nrate_hz = 600.0\n", r"fly\.toml:2: key 'mission\.rate_hz'.*\[10, 500\] Hz"),
    ("[compensation]\nrotor_limits = false\n[mission]\nsetpoint = 'torque'\n", r"rotor_limits.*torque"),
])
def test_a_bad_config_file_names_its_line_key_and_fix(text, match, tmp_path):
    f = tmp_path / "fly.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=match):
        build(tmp_path, "--config", str(f))


@pytest.mark.parametrize("argv, match", [
    (("--rate", "600"), r"^--rate: rate_hz must be in \[10, 500\] Hz"),
    (("--takeoff-alt", "0.1"), r"^--takeoff-alt: takeoff_alt_m must be in \[0\.3, 50\] m"),
    (("--max-error", "0"), r"^--max-error: max_error_m must be a positive"),
    (("--hold", "-1"), r"^--hold: hold_s must be"),
    (("--connect", "bogus:1"), r"--connect.*bad connection URL"),
    (("--profile", "arducopter-sitl", "--track-integral", "5"), r"^--track-integral: track_integral_per_s"),
])
def test_a_bad_flag_names_the_flag(argv, match, tmp_path):
    with pytest.raises(ConfigError, match=match):
        build(tmp_path, *argv)


def test_identify_reads_the_same_config(tmp_path, monkeypatch):
    """`quadlink identify --config FILE` and its flags go through the same layers; its own
    values (hold 1 s, its log directory) sit under them."""
    import quadlink.companion.identify as ident
    from quadlink.cli import identify as cli
    seen = {}

    def stop(base, law, *a, **k):
        seen["base"] = base
        raise SystemExit(0)
    monkeypatch.setattr(ident, "identify_config", stop)
    f = tmp_path / "fly.toml"
    f.write_text("[mission]\ntakeoff_alt_m = 1.5\n[link]\nconnect_timeout_s = 7.0\n")
    p = argparse.ArgumentParser()
    sub = p.add_subparsers()
    cli.add_parser(sub)
    assert "setpoint rate (default 100)" in sub.choices["identify"].format_help()
    args = p.parse_args(["identify", "--out", str(tmp_path / "p.toml"), "--config", str(f),
                         "--connect-timeout", "9", "--log", str(tmp_path / "l")])
    with pytest.raises(SystemExit):
        cli.run(args)
    b = seen["base"]
    assert b.mission.takeoff_alt_m == 1.5 and b.link.connect_timeout_s == 9.0 and b.mission.hold_s == 1.0
    assert b.log.dir == str(tmp_path / "l") and b.law.controller == "pid"
