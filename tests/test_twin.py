"""The offline twin (quadlink.offline.twin): its encoding is the companion's, its choices are
refused with the place and the fix, and the torque path is untouched. The twin against the
MAVLink lockstep flight: tests/test_twin_lockstep.py."""
from __future__ import annotations

import dataclasses
import math
import random

import numpy as np
import pytest

import controllers
from controllers import kernel as CK
from controllers.types import Command, Diagnostics, Reference, State
from quadlink.base import frames
from quadlink.base.config import ConfigError
from quadlink.companion.messages import Target
from quadlink.companion.setpoints import SetpointEncoder, ThrustScale, desired_euler_rates
from quadlink.offline import twin
from quadlink.offline.scenarios import load_scenario
from sim_bridge import inner
from sim_bridge.autopilot.common import SetpointRejected
from sim_bridge.autopilot.core import Autopilot
from sim_bridge.vehicle_config import load_sim_config

from test_fly_support import REPO, sim_config_file

N_RANDOM = 3000


def _command(rng, thrust_max, lim):
    """A random Command over every branch: thrust below 0 and above F_max, rates past the
    limit, attitudes to +-80 deg, desired rates large enough for the lead's cap."""
    u = lambda a: rng.uniform(-a, a)  # noqa: E731
    att = (u(1.4), u(1.4), u(math.pi))
    rates = tuple(u(2.0 * lim) for _ in range(3))
    thrust = rng.uniform(-0.2, 1.3) * thrust_max
    return Command(thrust, (0.0, 0.0, 0.0), att, rates, Diagnostics()), (u(60.0), u(60.0))


def _vehicle_parse(ap, msg):
    try:
        return ap.setpoints._parse_attitude_target(msg)
    except SetpointRejected:
        return None


@pytest.mark.parametrize("level", ["rates", "attitude"])
def test_the_twin_encodes_as_the_companion_sends_and_the_vehicle_takes(level):
    """SetpointEncoder.encode -> the vehicle's SET_ATTITUDE_TARGET parsing (its demand, NWU/FLU)
    against twin.encode, 3000 random commands, to 1e-9: thrust normalisation and clamping, the
    rate limit, the attitude quaternion, its lead over the attitude P and the yaw feed-forward
    (and a yaw rate past the limit refused by both)."""
    cfg = load_sim_config()
    ap = Autopilot(cfg)
    scn = load_scenario("nominal")
    vehicle = twin.TwinVehicle(cfg.gains, cfg.imperfections, cfg.limits.rate_max_rad_s)
    tw = twin.twin_params(level, scn, vehicle, 1e-3)
    hover = twin.served_hover(scn, cfg.imperfections)
    assert hover == pytest.approx(ap.params["MPC_THR_HOVER"], rel=1e-6)  # (served as float32)
    thrust = ThrustScale(scn.model.mass_kg * scn.model.g_m_s2 / hover, hover)
    lim = cfg.limits.rate_max_rad_s
    lead = (1.0 / ap.params["MC_ROLL_P"], 1.0 / ap.params["MC_PITCH_P"])  # setpoints.attitude_lead
    enc = SetpointEncoder(level, Target(), thrust, attitude_lead_s=lead if level == "attitude" else None)
    enc.rate_limit_rad_s = lim
    rng = random.Random(23)
    out, mem, inp, dem = np.zeros(CK.NOUT), np.zeros(64), np.zeros(CK.N_INP), np.zeros(twin.N_DEM)
    refused = 0
    for i in range(N_RANDOM):
        cmd, (dphi, dth) = _command(rng, thrust.thrust_max_n, lim)
        yaw_rate = rng.uniform(-1.2 * lim, 1.2 * lim) if i % 10 == 0 else rng.uniform(-2.0, 2.0)
        rate_d = (dphi, dth, yaw_rate)  # desired_euler_rates: the filter's rates, the reference's yaw rate
        msg, _ = enc.encode(cmd, (0.0, 0.0, 0.0), rate_d if enc.wants_attitude_rate else None)
        want = _vehicle_parse(ap, msg)
        out[CK.O_U1] = cmd.thrust_n
        out[CK.O_PHID:CK.O_PHID + 3] = cmd.att_d_euler_rad
        out[CK.O_P:CK.O_P + 3] = cmd.rate_d_b_rad_s
        mem[CK.M_HAS_FS], mem[CK.M_FS + 1], mem[CK.M_FS + 3] = 1.0, dphi, dth
        inp[CK.I_YAWRD] = yaw_rate
        ok = twin.encode(out, mem, inp, tw, dem)
        assert ok == (want is not None), (i, cmd, rate_d)
        if want is None:
            refused += 1
            continue
        if level == "rates":
            assert isinstance(want, inner.RateDemand)
            got = (*dem[:3], dem[5])
            ref = (*want.rate_flu_rad_s, want.thrust_norm)
        else:
            assert isinstance(want, inner.AttitudeDemand)
            got = (*dem[:5], dem[5])
            ref = (*want.q_nwu, want.yaw_rate_ff_rad_s, want.thrust_norm)
        assert np.max(np.abs(np.subtract(got, ref))) <= 1e-9, (i, got, ref)
    assert (refused > 0) == (level == "attitude")  # the yaw feed-forward past the limit


def test_the_desired_rates_the_twin_reads_are_the_controllers_status():
    """twin.encode reads the command filter's rates from the law's memory; the companion takes
    them from controller.status (desired_euler_rates): the same numbers after real updates."""
    scn = load_scenario("disturbed")
    ctrl = controllers.make_controller("absmc-ext", scn.model)
    _, mem = ctrl.arrays
    ref = Reference((1.0, 0.0, 1.0), (0.0, 0.5, 0.1), (-0.25, 0.0, 0.0), 0.0, 0.3, 0.0)
    st = State((0.9, 0.1, 0.8), (0.1, 0.4, 0.0), (0.05, -0.03, 0.1), (0.2, -0.1, 0.0))
    for _ in range(5):
        ctrl.update(st, ref, 0.01)
    ctrl.sync()
    want = desired_euler_rates(ctrl, ref)
    assert mem[CK.M_HAS_FS] == 1.0
    assert (mem[CK.M_FS + 1], mem[CK.M_FS + 3], ref.yaw_rate_rad_s) == want


def test_the_compiled_quaternion_is_the_frames_one():
    rng = random.Random(5)
    for _ in range(2000):
        e = (rng.uniform(-3, 3), rng.uniform(-1.5, 1.5), rng.uniform(-3.2, 3.2))
        assert np.max(np.abs(np.subtract(twin.euler_to_quat(*e), frames.euler_to_quat(e)))) <= 1e-15


def test_unknown_setpoint_is_refused_with_the_flag_and_the_choices():
    with pytest.raises(ConfigError, match=r"--setpoint 'rate'.*did you mean 'rates'.*attitude, rates, torque"):
        twin.check_setpoint("rate")
    from quadlink.cli.main import main
    assert main(["simulate", "--setpoint", "rats", "--duration", "0.1"]) != 0
    assert main(["compare", "--scenario", "nominal", "--sim-config", str(REPO / "configs" / "sim.toml")]) != 0


@pytest.mark.parametrize("key", ["rate_loop_delay_s", "motor_tau_s"])
def test_an_imperfection_shorter_than_the_physics_step_is_refused_with_file_key_and_fix(tmp_path, key):
    path = sim_config_file(tmp_path, **{key: "0.0004"})
    with pytest.raises(ConfigError, match=rf"sim.toml:\d+: key 'imperfections.{key}': 0.0004 s is shorter than "
                                          rf"the physics step \(0.001 s\) and (would be flown as 0 s|is a lag).*set it to 0 \(none\) or at least 0.001 s"):
        twin.load_twin_vehicle(path)
    ok = sim_config_file(tmp_path, **{key: "0.002"})
    assert getattr(twin.load_twin_vehicle(ok).imperfections, key) == 0.002


def test_a_scenario_delay_shorter_than_the_physics_step_is_refused_with_file_key_and_fix(tmp_path):
    text = (REPO / "configs" / "scenarios" / "sensor_noise.toml").read_text()
    assert "control_delay_s = 0.010" in text
    bad = tmp_path / "short_delay.toml"
    bad.write_text(text.replace("control_delay_s = 0.010", "control_delay_s = 0.0003"))
    with pytest.raises(ConfigError, match=r"short_delay.toml:\d+: key 'timing.control_delay_s': 0.0003 s is shorter "
                                          r"than the physics step \(0.001 s\).*set 0 \(none\) or at least 0.001 s"):
        load_scenario(bad)


def test_the_twin_refuses_the_ardupilot_personality(tmp_path):
    path = sim_config_file(tmp_path, autopilot='"ardupilot"')
    with pytest.raises(ConfigError, match=r"sim.toml:\d+: key 'autopilot': the offline twin flies the bundled "
                                          r"vehicle's PX4 personality only"):
        twin.load_twin_vehicle(path)


def test_torque_stays_the_default_and_the_engines_result():
    """simulate()'s default is the torque path, exactly engine.fly's flight (no 'setpoint' key:
    compare --json stays byte-identical); rates and attitude are other flights."""
    from quadlink.offline import engine
    from quadlink.offline.simulate import simulate
    scn = load_scenario("disturbed")
    scn = dataclasses.replace(scn, timing=dataclasses.replace(scn.timing, duration_s=4.0, steady_from_s=2.0))
    a = simulate("pid", scn, control_rate_hz=250.0).metrics
    b = engine.fly("pid", scn, control_rate_hz=250.0).metrics
    a.pop("wall_s"), b.pop("wall_s")
    assert a == b and "setpoint" not in a
    r = simulate("pid", scn, control_rate_hz=250.0, setpoint="rates").metrics
    assert r["setpoint"] == "rates" and r["steady_rms_error_m"] != a["steady_rms_error_m"]
    with pytest.raises(ValueError, match="compiled engine only"):
        simulate("pid", scn, setpoint="rates", engine="python")


def _vehicle_loop(controller, scn, setpoint, cfg, x0, duration_s, rate_hz, phase):
    """The twin's flight stepped in Python from the real parts: the controller's update(), the
    companion's SetpointEncoder, the vehicle's SET_ATTITUDE_TARGET parsing and its delay queue
    (sim_bridge.autopilot.setpoints), InnerLoops, Physics or LaggedPhysics; the states at the
    control ticks. A start in the air begins with the rotors' lag at the first command (the
    twin's convention: the vehicle's rotors had been there)."""
    from collections import deque
    from controllers.common import new_state
    from sim_bridge.imperfections import LaggedPhysics
    from sim_bridge.physics import Physics
    ap = Autopilot(cfg)
    v, imp = scn.true_vehicle, cfg.imperfections
    hover = twin.served_hover(scn, imp)
    loops = inner.InnerLoops(v.mass_kg * (1.0 + imp.hover_param_error), v.g_m_s2, v.kp_n_s2, v.cd_nm_s2,
                             v.arm_m, v.rotor_speed_max_rad_s, cfg.gains)
    kw = dict(disturbance=scn.disturbance(), dt_s=1e-3, x0=x0, wind=scn.wind())
    phys = LaggedPhysics(v, imp.motor_tau_s, **kw) if imp.motor_tau_s > 0 else Physics(v, **kw)
    m = scn.model
    lead = (1.0 / cfg.gains.mc_roll_p, 1.0 / cfg.gains.mc_pitch_p) if setpoint == "attitude" else None
    enc = SetpointEncoder(setpoint, Target(), ThrustScale(m.mass_kg * m.g_m_s2 / hover, hover), attitude_lead_s=lead)
    enc.rate_limit_rad_s = cfg.limits.rate_max_rad_s
    ctrl = controllers.make_controller(controller, m)
    delay = round(round(imp.rate_loop_delay_s * 1000.0) / 1000.0 / 1e-3)
    every = round(1000.0 / rate_hz)
    pending = deque()
    demand = _vehicle_parse(ap, enc.neutral(phys.x[8]))
    xs, first = [], x0 is not None and imp.motor_tau_s > 0
    for k in range(round(duration_s * 1000.0)):
        if k % every == 0:
            x = phys.x
            ref = scn.trajectory.sample(phys.t_s)
            cmd = ctrl.update(new_state(x[0:3], x[3:6], x[6:9], x[9:12]), ref, every * 1e-3)
            rate_d = desired_euler_rates(ctrl, ref) if enc.wants_attitude_rate else None
            d = _vehicle_parse(ap, enc.encode(cmd, x[6:9], rate_d, ref)[0])
            if d is not None:
                pending.append((k + delay, d))
            xs.append(x)
        if (k + phase) % 4 == 0:
            while pending and pending[0][0] <= k:
                demand = pending.popleft()[1]
            thrust, mm = loops.update(phys.x, demand, 0.004, phys.landed, phys.saturated)
            phys.set_command(thrust, *mm)
            if first:
                phys._lagged[:] = phys._target
                first = False
        phys.step()
    return np.array(xs)


@pytest.mark.parametrize("setpoint", ["rates", "attitude"])
@pytest.mark.parametrize("start", ["ground, ideal vehicle", "hover, imperfect vehicle"])
def test_the_twin_is_the_vehicles_loops_step_by_step(tmp_path, setpoint, start):
    """The compiled twin against _vehicle_loop's real parts over 3 s, every state at every
    control tick to 1e-9: the encoding, the rate-loop delay, the motor lag, the hover
    parameter, the 250 Hz ticks at their phase, the rate PID and the attitude P, ground contact."""
    imperfect = start.startswith("hover")
    path = sim_config_file(tmp_path, rate_loop_delay_s="0.01", motor_tau_s="0.015",
                           hover_param_error="0.05") if imperfect else None
    cfg = load_sim_config(path)
    scn = load_scenario("disturbed_unknown_drag")
    x0 = (1.0, 0.0, 1.0) + (0.0,) * 9 if imperfect else None
    phase = 3 if imperfect else 0
    want = _vehicle_loop("absmc-ext", scn, setpoint, cfg, x0, 3.0, 100.0, phase)
    got = twin.fly("absmc-ext", scn, setpoint=setpoint, vehicle=twin.load_twin_vehicle(path), duration_s=3.0,
                   control_rate_hz=100.0, x0=x0, inner_phase=phase).log
    cols = ("x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "phi_dot", "theta_dot", "psi_dot")
    g = np.column_stack([got[c] for c in cols])
    assert g.shape == want.shape == (300, 12)
    assert np.max(np.abs(g[:, 2])) > 0.5  # (it flew)
    assert np.max(np.abs(g - want)) <= 1e-9, np.max(np.abs(g - want), axis=0)


def test_a_sweep_flies_its_setpoint_and_a_torque_sweep_keeps_its_hash(tmp_path):
    """[sweep] setpoint = "rates": every row is the twin's flight of that flight (fly_one, not
    the torque batch), the spec's hash covers it, and a spec without the key hashes as before."""
    from quadlink.sweep import flights
    from quadlink.sweep.runner import run_sweep
    from quadlink.sweep.spec import load_spec
    from test_sweep_support import SMALL, rows, write_spec
    text = SMALL.format(flights=2, extra="")
    torque = load_spec(write_spec(tmp_path / "t", text=text))
    spec = load_spec(write_spec(tmp_path / "r", text=text.replace("seed = 7\n", 'seed = 7\nsetpoint = "rates"\n')))
    assert torque.setpoint == "torque" and spec.setpoint == "rates"
    assert "setpoint" not in torque.definition() and "setpoint" not in torque.to_json()
    assert spec.digest() != torque.digest()
    assert run_sweep(spec, tmp_path / "out", workers=1).flown == 2
    got = rows(tmp_path / "out")
    assert len(got) == 4
    for r in got:
        _, res = flights.fly(spec, r["flight_id"], r["controller"])
        assert res.metrics["setpoint"] == "rates"
        assert r["steady_rms_error_m"] == pytest.approx(res.metrics["steady_rms_error_m"], rel=1e-12)
        _, tq = flights.fly(torque, r["flight_id"], r["controller"])
        assert r["steady_rms_error_m"] != tq.metrics["steady_rms_error_m"]
    bad = write_spec(tmp_path / "b", text=text.replace("seed = 7\n", 'seed = 7\nsetpoint = "rate"\n'))
    with pytest.raises(ConfigError, match=r"small.toml:\d+: key 'sweep.setpoint' 'rate': unknown setpoint "
                                          r"level \(did you mean 'rates'\?\)"):
        load_spec(bad)
