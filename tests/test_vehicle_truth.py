"""The bundled vehicle's truth and its defaults: a true vehicle set in sim.toml, independent
of what a companion is told, found from the outside; the ideal vehicle unchanged by
[imperfections] at their defaults; the new settings validated as every other."""
import dataclasses
import re

import numpy as np
import pytest

from imperfect_vehicle import flying, hover_in_offboard, param, step
from test_fly_support import REPO
from test_vehicle_udp import mavlink, rates

from quadlink.base.config import ConfigError, load_toml
from sim_bridge.imperfections import Imperfections, LaggedPhysics
from sim_bridge.params import VehicleParams
from sim_bridge.physics import Physics
from sim_bridge.sim_vehicle import SimVehicle
from sim_bridge.vehicle_config import load_sim_config

STEP_S = 0.01  # 100 Hz lockstep (the default QL_LOCKSTEP_HZ)


def test_true_vehicle_in_sim_toml_is_what_flies_whatever_the_companion_believes(tmp_path):
    """sim.toml [vehicle] makes a heavier, draggier, stiffer-to-roll vehicle than the paper's
    (what `quadlink fly` is told by default), and [imperfections] hover_param_error has it
    serve a hover thrust 7 % high (ArduCopter SITL: 0.39 for 0.365). Thrust legs in offboard
    give the true mass (F_max over the acceleration per unit thrust), the true hover thrust
    and the vertical drag; a torque pulse gives the true roll inertia."""
    truth = dict(mass_kg=0.6, kfz_n_s_m=0.3, ixx_kg_m2=5.0e-3)
    told = VehicleParams(**load_toml(REPO / "configs" / "vehicle.toml")["vehicle"])
    with flying(tmp_path, vehicle=truth, hover_param_error=0.07) as api:
        hover = param(api, "MPC_THR_HOVER")
        kp, w_max, arm = param(api, "QL_KP"), param(api, "QL_ROT_MAX"), param(api, "QL_ARM_M")
        f_max = 4.0 * kp * w_max ** 2
        hover_in_offboard(api, hover)
        thrust, climb = [], []
        for dt_hover in (0.04, -0.04, 0.02, -0.03):
            for _ in range(50):
                thrust.append(hover + dt_hover)
                climb.append(-step(api, rates(thrust=thrust[-1]))["LOCAL_POSITION_NED"].vz)
        # roll inertia: a torque pulse on the direct path (SET_ACTUATOR_CONTROL_TARGET)
        u_roll, roll_rate = 0.02, []
        for _ in range(6):
            ctl = mavlink.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [u_roll, 0, 0, hover, 0, 0, 0, 0])
            roll_rate.append(step(api, ctl)["ATTITUDE"].rollspeed)
    thrust, climb = np.array(thrust), np.array(climb)
    acc = (climb[2:] - climb[:-2]) / (2 * STEP_S)  # at samples 1 .. n-2
    t_mid, v_mid = thrust[1:-1], climb[1:-1]
    same = (thrust[2:] == thrust[1:-1]) & (thrust[:-2] == thrust[1:-1])  # not across a thrust change
    (c1, c0, c2), *_ = np.linalg.lstsq(np.c_[t_mid, np.ones_like(t_mid), v_mid][same], acc[same], rcond=None)
    mass, drag_per_kg, true_hover = f_max / c1, -c2, -c0 / c1
    alpha = np.polyfit(STEP_S * np.arange(1, 6), roll_rate[1:], 1)[0]
    ixx = u_roll * kp * arm * w_max ** 2 / alpha
    print(f"true vehicle: mass {mass:.4f} kg (truth {truth['mass_kg']}, told {told.mass_kg}), "
          f"kfz/m {drag_per_kg:.4f} 1/s (truth {truth['kfz_n_s_m'] / truth['mass_kg']:.4f}), "
          f"Ixx {ixx:.3e} (truth {truth['ixx_kg_m2']:.3e}), hover {true_hover:.4f} (served {hover:.4f}), "
          f"g {-c0:.3f}")
    assert mass == pytest.approx(truth["mass_kg"], rel=0.01)
    assert abs(mass - told.mass_kg) > 0.1
    assert drag_per_kg == pytest.approx(truth["kfz_n_s_m"] / truth["mass_kg"], rel=0.05)
    assert ixx == pytest.approx(truth["ixx_kg_m2"], rel=0.03)
    exact_hover = truth["mass_kg"] * told.g_m_s2 / f_max
    assert true_hover == pytest.approx(exact_hover, rel=0.01)
    assert hover == pytest.approx(1.07 * exact_hover, rel=1e-6)  # what the vehicle says


def _scripted_flight(cfg) -> list:
    """Arm, take off, then rate setpoints in offboard, in process: every message sent, packed."""
    from test_vehicle_autopilot import wire
    veh = SimVehicle(cfg)
    codec = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    out = []

    def run(n_ticks, msg=None):
        for _ in range(n_ticks):
            if msg is not None:
                veh.handle(wire(msg), "api")
            veh.advance(10)
            veh.telemetry("api", ("ATTITUDE", "LOCAL_POSITION_NED"))
            out.extend(m.pack(codec) for _, m in veh.drain())

    hover = cfg.vehicle.mass_kg * cfg.vehicle.g_m_s2 / cfg.vehicle.thrust_max_n

    def sp(p=0.0, t=hover):
        return mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 128, [1, 0, 0, 0], p, 0, 0, t)

    run(5, sp(t=0.0))
    run(1, mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    run(1, mavlink.MAVLink_command_long_message(1, 1, 22, 0, 0, 0, 0, 0, 0, 0, float("nan")))
    run(300, sp(t=0.0))
    run(60, sp())
    run(1, mavlink.MAVLink_command_long_message(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0))
    run(100, sp(p=0.3))
    assert veh.ap.mode_name.startswith("OFFBOARD") and veh.physics.crash is None
    return out


def test_default_imperfections_are_the_ideal_vehicle(tmp_path):
    """configs/sim.toml's [imperfections] are all off, the vehicle then runs the ideal paths
    (plain Physics, no wander, no state history, setpoints straight to the loops), and a flight
    with the table written out at its defaults is byte for byte a flight without it."""
    cfg = load_sim_config()
    assert cfg.imperfections == Imperfections() and cfg.imperfections.describe() == ""
    assert all(getattr(cfg.imperfections, f.name) == 0 for f in dataclasses.fields(Imperfections)
               if f.name != "wander_tau_s")
    veh = SimVehicle(cfg)
    assert type(veh.physics) is Physics and veh.wander is None and veh._history is None
    assert veh.ap.setpoints.delay_s == 0.0 and veh._sample() is None
    text = (REPO / "configs" / "sim.toml").read_text()
    start = text.index("[imperfections]")
    without = text[:start] + text[text.index("[reboot]"):]
    path = tmp_path / "sim.toml"
    path.write_text(without.replace('vehicle_file = "vehicle.toml"',
                                    f'vehicle_file = "{REPO / "configs" / "vehicle.toml"}"'))
    assert _scripted_flight(cfg) == _scripted_flight(load_sim_config(path))


def test_an_imperfect_vehicle_runs_the_lagged_physics_and_a_different_flight():
    """The same script with a motor lag and a rate-loop delay flies differently (the test
    above compares something that can differ)."""
    cfg = load_sim_config()
    imp = dataclasses.replace(cfg, imperfections=Imperfections(rate_loop_delay_s=0.02, motor_tau_s=0.02))
    assert type(SimVehicle(imp).physics) is LaggedPhysics
    assert imp.imperfections.describe() == "rate-loop delay 20 ms, motor lag 20 ms"
    assert _scripted_flight(cfg) != _scripted_flight(imp)


@pytest.mark.parametrize("line, words", [
    ("rate_loop_dealy_s = 0.02", ("imperfections.rate_loop_dealy_s", "unknown key", "rate_loop_delay_s")),
    ("motor_tau_s = nan", ("imperfections.motor_tau_s", "must be finite")),
    ("telemetry_latency_s = -0.01", ("imperfections.telemetry_latency_s", "[0, 0.5] s (0: none)")),
    ("wander_m = -1.0", ("imperfections.wander_m", "[0, 100] m")),
    ("rate_loop_delay_s = 0.3", ("imperfections.rate_loop_delay_s", "[0, 0.25] s")),
    ("hover_param_error = 0.6", ("imperfections.hover_param_error", "[-0.5, 0.5]")),
])
def test_bad_imperfections_name_file_line_key_and_fix(tmp_path, line, words):
    text = (REPO / "configs" / "sim.toml").read_text().replace(
        'vehicle_file = "vehicle.toml"', f'vehicle_file = "{REPO / "configs" / "vehicle.toml"}"')
    key = line.split()[0].replace("dealy", "delay")
    text, n = re.subn(rf"(?m)^{key}\s*=[^#\n]*", line + " ", text)
    assert n == 1
    path = tmp_path / "sim.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_sim_config(path)
    lineno = text[:text.index(line)].count("\n") + 1
    assert f"{path}:{lineno}" in str(e.value), str(e.value)
    for w in words:
        assert w in str(e.value), str(e.value)


def test_a_bad_true_vehicle_key_in_sim_toml_names_it(tmp_path):
    text = (REPO / "configs" / "sim.toml").read_text().replace(
        'vehicle_file = "vehicle.toml"', f'vehicle_file = "{REPO / "configs" / "vehicle.toml"}"')
    path = tmp_path / "sim.toml"
    path.write_text(text + "\n[vehicle]\nmass_kgg = 0.6\n")
    with pytest.raises(ConfigError, match=r"vehicle\.mass_kgg.*unknown key.*did you mean 'mass_kg'"):
        load_sim_config(path)
    path.write_text(text + "\n[vehicle]\nmass_kg = -0.6\n")
    with pytest.raises(ConfigError, match=r"sim\.toml:\d+: key 'vehicle\.mass_kg'.*positive"):
        load_sim_config(path)
    path.write_text(text + "\n[vehicle]\nmass_kg = 0.6\n")
    assert load_sim_config(path).vehicle == dataclasses.replace(VehicleParams(), mass_kg=0.6)
