"""What the companion learns about a real autopilot's vehicle and loop (docs/autopilots.md):
the hover thrust learned in flight (quadlink.companion.hover), the velocity made to agree with
the position (quadlink.companion.velocity), and the options that tell the latency
compensation the autopilot's rate loop. Sans-I/O: samples and `now` in."""
from __future__ import annotations

import math

import pytest

from quadlink.companion.hover import HoverLearnConfig, HoverLearner
from quadlink.companion.velocity import VelocityBlend

G = 9.81


def fly_vertical(true_hover, said_hover, seconds=20.0, dt=0.01, cfg=None, amp_m=0.0, period_s=8.0,
                 history=None):
    """A point mass whose collective T gives a_z = g (T cos / true_hover - 1), held on a
    height reference (0, or a sine of amp_m) by a PD law with the reference's acceleration
    fed forward, believing `learner.hover` (as the companion's scaling does). `history`:
    (t, hover) of every tick appended."""
    lr = HoverLearner(said_hover, G, cfg or HoverLearnConfig(enabled=True))
    z = vz = 0.0
    t = 0.0
    w = 2.0 * math.pi / period_s
    while t < seconds:
        zr, vr, ar = amp_m * math.sin(w * t), amp_m * w * math.cos(w * t), -amp_m * w * w * math.sin(w * t)
        a_cmd = ar - 2.0 * (z - zr) - 3.0 * (vz - vr)
        T = lr.hover * (1.0 + a_cmd / G)
        lr.update(t, T, 1.0, vz)
        az = G * (T / true_hover - 1.0)
        vz += az * dt
        z += vz * dt
        t += dt
        if history is not None:
            history.append((t, lr.hover))
    return lr, z


def test_the_hover_thrust_is_learned_from_the_climb_it_gives():
    # ArduCopter 4.7 SITL: MOT_THST_HOVER says 0.39, the vehicle hovers at 0.365
    lr, z = fly_vertical(0.365, 0.39)
    assert lr.hover == pytest.approx(0.365, abs=0.002)
    assert abs(z) < 0.005 and not lr.clamped


def test_the_learned_hover_thrust_stays_on_the_truth_while_the_vehicle_accelerates_up_and_down():
    """Climbing and sinking (a 1 m sine, 8 s): the climb's acceleration is what tells a
    thrust that accelerates from one that hovers, so the estimate must stay on the truth
    throughout, not only once the vehicle is still (a learner fed the vertical velocity with
    the wrong sign is off by 0.016 here)."""
    history = []
    fly_vertical(0.365, 0.39, seconds=30.0, amp_m=1.0, history=history)
    after_warmup = [h for t, h in history if t >= 10.0]
    assert max(abs(h - 0.365) for h in after_warmup) <= 0.002


def test_believing_the_parameter_leaves_the_height_offset_the_learner_removes():
    cfg = HoverLearnConfig(enabled=True, warmup_s=1e9)  # never believes what it measures
    lr, z = fly_vertical(0.365, 0.39, cfg=cfg)
    assert lr.hover == 0.39 and z > 0.1  # the vehicle sits above the reference (a0 a1 = 2: 0.33 m)


def test_a_learner_that_disagrees_too_much_is_kept_within_its_bound():
    lr, _ = fly_vertical(0.8, 0.4, seconds=10.0)
    assert lr.clamped and lr.hover == pytest.approx(0.4 * 1.3)


def test_non_finite_and_steeply_tilted_samples_are_skipped():
    lr = HoverLearner(0.5, G, HoverLearnConfig(enabled=True, warmup_s=0.01))
    lr.update(0.0, 0.5, 1.0, 0.0)
    for k, sample in enumerate([(math.nan, 1.0, 0.0), (0.5, 1.0, math.inf), (0.9, 0.5, 0.0), (1.5, 1.0, 0.0)]):
        assert lr.update(0.01 * (k + 1), *sample) == 0.5
    with pytest.raises(ValueError, match="hover thrust"):
        HoverLearner(1.2, G, HoverLearnConfig())
    with pytest.raises(ValueError, match="tau_s"):
        HoverLearnConfig(tau_s=0.0)


def test_a_velocity_that_disagrees_with_the_position_takes_its_slow_part_from_it():
    # moving at 0.5 m/s in x while the estimate's velocity says 0.2 m/s (PX4 SIH-like bias)
    vb = VelocityBlend(1.0)
    out = None
    for k in range(1, 1001):
        t = 0.03 * k
        out = vb.update(t, (0.5 * t, 0.0, 0.0), (0.2, 0.0, 0.0))
    assert out[0] == pytest.approx(0.5, abs=0.01) and out[1:] == pytest.approx((0.0, 0.0), abs=1e-9)


def test_the_blend_uses_the_autopilot_clock_and_ignores_repeats_and_gaps():
    vb = VelocityBlend(1.0)
    vb.update(1.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    # the same sample again (a repeated message), then one from before it (reordered)
    assert vb.update(1.0, (5.0, 0.0, 0.0), (0.0, 0.0, 0.0)) == (0.0, 0.0, 0.0)
    assert vb.update(0.9, (9.0, 0.0, 0.0), (0.0, 0.0, 0.0)) == (0.0, 0.0, 0.0)
    assert vb.update(float("nan"), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0)) == (1.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="tau"):
        VelocityBlend(0.0)


def parse(*argv):
    import argparse
    from quadlink.cli import fly
    p = argparse.ArgumentParser()
    fly.add_parser(p.add_subparsers())
    return p.parse_args(["fly", *argv])


def test_the_options_reach_the_flight_config(tmp_path):
    from quadlink.cli.fly import build_config
    cfg = build_config(parse("--rate-loop-delay", "0.06", "--rate-loop-tau", "0.05", "--learn-hover",
                             "--velocity-from-position", "1", "--position-delay", "0.1",
                             "--track-integral", "0.5", "--log", str(tmp_path / "log")))
    assert cfg.predict.extra_s == 0.06 and cfg.predict.rate_tau_s == 0.05
    assert cfg.predict.max_horizon_s == 0.1 and cfg.predict.position_extra_s == 0.1  # capped at 0.1 + 0.06
    assert cfg.hover_learn.enabled and cfg.compensation.velocity_from_position_s == 1.0
    assert cfg.compensation.track_integral_per_s == 0.5 and cfg.model.rotor_limits
    own = tmp_path / "draggy.toml"
    own.write_text("[vehicle]\nkfx_n_s_m = 0.486\n")
    free = build_config(parse("--no-rotor-limits", "--vehicle", str(own), "--log", str(tmp_path / "log3")))
    assert not free.model.rotor_limits and free.model.kfx_n_s_m == 0.486
    from quadlink.base.config import ConfigError
    with pytest.raises(ConfigError, match="--no-rotor-limits.*torque"):
        build_config(parse("--no-rotor-limits", "--setpoint", "torque", "--log", str(tmp_path / "log4")))
    plain = build_config(parse("--log", str(tmp_path / "log2")))
    assert plain.predict.extra_s == 0.0 and not plain.hover_learn.enabled
    assert plain.compensation.velocity_from_position_s == 0.0 and plain.compensation.track_integral_per_s == 0.0


@pytest.mark.parametrize("argv, names", [(("--rate-loop-delay", "2"), "--rate-loop-delay"),
                                         (("--rate-loop-tau", "nan"), "--rate-loop-tau"),
                                         (("--velocity-from-position", "-1"), "--velocity-from-position"),
                                         (("--position-delay", "-0.1"), "--position-delay"),
                                         (("--track-integral", "nan"), "--track-integral"),
                                         (("--track-integral", "-0.5"), "--track-integral"),
                                         (("--track-integral", "3"), "--track-integral")])
def test_bad_loop_options_are_refused_naming_the_option(argv, names, tmp_path):
    from quadlink.base.config import ConfigError
    from quadlink.cli.fly import build_config
    with pytest.raises(ConfigError, match=names):
        build_config(parse(*argv, "--log", str(tmp_path / "log")))


def test_a_vehicle_description_replaces_only_the_keys_it_names(tmp_path):
    """--vehicle FILE: the model the laws are told; what it leaves out stays the paper
    vehicle's, and it replaces a profile's drag."""
    import dataclasses
    from quadlink.cli.fly import build_config
    paper = build_config(parse("--scenario", "nominal", "--log", str(tmp_path / "a"))).model
    own = tmp_path / "mine.toml"
    own.write_text("[vehicle]\nkfy_n_s_m = 0.2\n")
    m = build_config(parse("--vehicle", str(own), "--log", str(tmp_path / "c"))).model
    assert m.kfy_n_s_m == 0.2 and m.kfx_n_s_m == paper.kfx_n_s_m and m.mass_kg == paper.mass_kg
    changed = {f.name for f in dataclasses.fields(paper) if getattr(paper, f.name) != getattr(m, f.name)}
    assert changed == {"kfy_n_s_m"}
    over = build_config(parse("--profile", "px4-sih", "--vehicle", str(own), "--log", str(tmp_path / "d"))).model
    assert over.kfy_n_s_m == 0.2 and over.kfx_n_s_m == paper.kfx_n_s_m and not over.rotor_limits


@pytest.mark.parametrize("name", ["px4-sih", "arducopter-sitl"])
def test_a_profile_tells_the_laws_only_its_drag(name, tmp_path):
    """`fly --profile NAME` (what the retired configs/vehicles/NAME.toml told by hand): the model
    the laws are told is the paper vehicle's but for the drag, kf = the profile's kf/m x the
    mass on every axis; the rotors' limits come off (the autopilot allocates) as it says."""
    import dataclasses
    from quadlink.cli.fly import build_config
    from quadlink.ident.profile import load_profile
    prof = load_profile(name)
    paper = build_config(parse("--scenario", "nominal", "--log", str(tmp_path / "a"))).model
    told = build_config(parse("--scenario", "nominal", "--profile", name, "--log", str(tmp_path / "b"))).model
    for ax in "xyz":
        assert getattr(told, f"kf{ax}_n_s_m") / told.mass_kg == pytest.approx(getattr(prof.drag, f"{ax}_per_s"))
    changed = {f.name for f in dataclasses.fields(paper) if getattr(paper, f.name) != getattr(told, f.name)}
    assert changed == {"kfx_n_s_m", "kfy_n_s_m", "kfz_n_s_m"} | ({"rotor_limits"} if not prof.loop.rotor_limits else set())
    # the drags the hand-written files held (PX4 SIH's SIH_KDV / SIH_MASS = 1.0 1/s; ArduCopter's
    # 0.25 from absmc-ext's rho, 0.6 for bsc's lag) are what identify measured, to within these
    lo, hi = {"px4-sih": (0.5, 1.4), "arducopter-sitl": (0.2, 0.35)}[name]
    assert all(lo <= getattr(prof.drag, f"{ax}_per_s") <= hi for ax in "xyz")


@pytest.mark.parametrize("argv, match", [(("--vehicle", "px4-sih"), r"--vehicle 'px4-sih': not a file.*--profile.*px4-sih"),
                                         (("--gains", "autopilt"), "unknown gains file 'autopilt'.*did you mean 'autopilot'")])
def test_an_unknown_vehicle_or_gains_name_is_refused_naming_the_fix(argv, match, tmp_path):
    from quadlink.base.config import ConfigError
    from quadlink.cli.fly import build_config
    with pytest.raises(ConfigError, match=match):
        build_config(parse(*argv, "--log", str(tmp_path / "log")))


def test_a_bad_key_in_a_vehicle_description_names_its_line(tmp_path):
    from quadlink.base.config import ConfigError
    from quadlink.cli.fly import build_config
    bad = tmp_path / "v.toml"
    bad.write_text("[vehicle]\nkfx_n_s = 0.1\n")
    with pytest.raises(ConfigError, match=r"v.toml:2.*kfx_n_s.*did you mean 'kfx_n_s_m'"):
        build_config(parse("--vehicle", str(bad), "--log", str(tmp_path / "log")))


def test_the_autopilot_gains_slow_only_the_bias_of_absmc_bias():
    import dataclasses
    from quadlink.base.gains import load_gains
    for name in ("bsc", "absmc", "absmc-ext", "pid"):
        assert load_gains(name, "autopilot") == load_gains(name)
    a, d = load_gains("absmc-bias", "autopilot"), load_gains("absmc-bias")
    assert a.gamma_b_pos_1_s2 == (5.0, 5.0, 2.0) and d.gamma_b_pos_1_s2 == (60.0, 60.0, 10.0)
    assert dataclasses.replace(a, gamma_b_pos_1_s2=d.gamma_b_pos_1_s2) == d


@pytest.mark.parametrize("name", ["px4-sih", "arducopter-sitl"])
def test_a_profiles_gains_change_only_what_it_names_and_fly_flies_them(name, tmp_path):
    """A profile's [gains.LAW] (what the retired configs/gains/px4-sih.toml was by hand): each
    law's gains are configs/controllers.toml's but for the keys the profile names; `fly
    --profile` flies the law with them, and `--gains` names others instead."""
    import dataclasses
    from quadlink.base.gains import load_gains
    from quadlink.cli.fly import build_config
    from quadlink.ident.profile import load_profile
    prof = load_profile(name)
    for law in ("bsc", "absmc", "absmc-ext", "absmc-bias", "pid"):
        a, d = prof.law_gains(law), load_gains(law)
        named = set(prof.gains.get(law, {}))
        assert {f.name for f in dataclasses.fields(d) if getattr(a, f.name) != getattr(d, f.name)} <= named
        assert dataclasses.replace(d, **prof.gains.get(law, {})) == a
    cfg = build_config(parse("--profile", name, "--controller", "pid", "--log", str(tmp_path / "a")))
    assert cfg.controller_obj.gains == prof.law_gains("pid")
    other = build_config(parse("--profile", name, "--controller", "pid", "--gains", "autopilot",
                               "--log", str(tmp_path / "b")))
    assert other.controller_obj is None and other.law.gains == "autopilot"
