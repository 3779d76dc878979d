"""Every config file and CLI input is validated before anything flies or binds a port: a bad
value exits 2 with a message naming the file, line and key (or the flag) and the valid choices.

Most cases run in-process through quadlink.cli.main with socket bind/connect forbidden, so a
case that got past validation fails loudly instead of flying; a few run as real subprocesses.
"""
import socket
import subprocess
import sys
import time

import pytest

from quadlink.cli.main import main
from quadlink.base.config import ConfigError, build_dataclass
from quadlink.offline.scenarios import load_scenario, load_vehicle
from quadlink.base.trajectories import make_trajectory
from sim_bridge.disturbances import from_config
from sim_bridge.noise import NoiseSpec
from sim_bridge.vehicle_config import CONFIG_DIR, load_sim_config

VEHICLE = CONFIG_DIR / "vehicle.toml"


@pytest.fixture
def no_sockets(monkeypatch):
    """Validation must finish before any socket is bound or connected."""
    def refuse(self, *a, **k):
        raise AssertionError("a socket was bound or connected before validation finished")
    monkeypatch.setattr(socket.socket, "bind", refuse)
    monkeypatch.setattr(socket.socket, "connect", refuse)


# Bad config files: name -> content. `{vehicle}` is the bundled vehicle.toml.
FILES = {
    "traj_type.toml": '[trajectory]\nkind = "helix"\nradius_m = "big"\n',
    "traj_nan.toml": '[trajectory]\nkind = "helix"\nomega_rad_s = nan\n',
    "traj_kind.toml": '[trajectory]\nkind = "helx"\n',
    "traj_key.toml": '[trajectory]\nkind = "circle"\nradius = 2.0\n',
    "noise_neg.toml": '[noise]\npos_m = -0.1\n',
    "dist_nan.toml": '[disturbance]\nkind = "constant"\nvalue = {x = nan}\n',
    "dist_kind.toml": '[disturbance]\nkind = "gust"\n',
    "timing.toml": '[timing]\nduration_s = 30.0\nsteady_from_s = 40.0\n',
    "rate300.toml": '[timing]\ncontrol_rate_hz = 300.0\n',
    "neg_duration.toml": '[timing]\nduration_s = -5.0\n',
    "scn_name.toml": '[scenario]\nname = 3\n',
    "scn_table.toml": '[scenario]\nname = "x"\n[timng]\nduration_s = 1.0\n',
    "truth_typo.toml": '[true_vehicle]\nmass_kg = 0.5\nkfx_n_sm = 0.1\n',
    "truth_neg_drag.toml": '[true_vehicle]\nkfx_n_s_m = -0.1\n',
    "gains_typo.toml": '[absmc-ext]\nc0_pos = [1.0, 1.0, 1.0]\n',
    "gains_table.toml": '[absmcext]\n',
    "sim_key.toml": 'vehicle_file = "{vehicle}"\n[links]\napi_bind_prt = 1\n',
    "sim_table.toml": 'vehicle_file = "{vehicle}"\n[flght]\n',
    "sim_range.toml": 'vehicle_file = "{vehicle}"\n[flight]\ntakeoff_alt_m = -3.0\n',
    "sim_port.toml": 'vehicle_file = "{vehicle}"\n[links]\napi_remote_port = 0\n',
    "sim_port_hi.toml": 'vehicle_file = "{vehicle}"\n[links]\ngcs_bind_port = 70000\n',
    "sim_positive.toml": 'vehicle_file = "{vehicle}"\n[limits]\nvel_max_m_s = -1.0\n',
    "sim_autopilot.toml": 'vehicle_file = "{vehicle}"\nautopilot = "apm"\n',
    "sim_rate.toml": 'vehicle_file = "{vehicle}"\n[rates.api]\nATTITUDE = 5000.0\n',
    "sim_stream.toml": 'vehicle_file = "{vehicle}"\n[rates.api]\nATTITUDES = 5.0\n',
    "sim_vfile.toml": 'vehicle_file = "nope.toml"\n',
    "sim_lockstep.toml": 'vehicle_file = "{vehicle}"\n[timing]\nlockstep_hz = 33.0\n',
    "sim_guid.toml": 'vehicle_file = "{vehicle}"\n[ardupilot]\nguid_timeout_s = 99.0\n',
    "not_toml.toml": '[vehicle\nmass_kg = 1\n',
}

# (command line, words the error must contain). "{d}" is the directory of FILES.
CASES = [
    # simulate
    ("simulate --controller bsk", ["unknown controller 'bsk'", "did you mean 'bsc'", "absmc-ext"]),
    ("simulate --scenario nominl", ["unknown scenario 'nominl'", "did you mean 'nominal'", "sensor_noise"]),
    ("simulate --duration inf", ["--duration", "finite"]),
    ("simulate --duration nan", ["--duration"]),
    ("simulate --duration 0", ["--duration"]),
    ("simulate --switch sign --controller pid", ["no sliding-mode switch"]),
    ("simulate --gains {d}/missing.toml", ["missing.toml", "file not found"]),
    ("simulate --gains {d}/gains_typo.toml", ["gains_typo.toml:2", "absmc-ext.c0_pos", "did you mean 'c0_pos_1_s'"]),
    ("simulate --controller pid --gains {d}/gains_typo.toml", ["gains_typo.toml:2", "did you mean 'c0_pos_1_s'"]),
    ("simulate --gains {d}/gains_table.toml", ["gains_table.toml:1", "did you mean 'absmc-ext'"]),
    ("simulate --scenario {d}/traj_type.toml", ["traj_type.toml:3", "trajectory.radius_m", "expected a number"]),
    ("simulate --scenario {d}/traj_nan.toml", ["traj_nan.toml:3", "trajectory.omega_rad_s", "finite"]),
    ("simulate --scenario {d}/traj_kind.toml", ["traj_kind.toml:2", "did you mean 'helix'", "figure8"]),
    ("simulate --scenario {d}/traj_key.toml", ["traj_key.toml:3", "did you mean 'radius_m'"]),
    ("simulate --scenario {d}/noise_neg.toml", ["noise_neg.toml:2", "noise.pos_m", ">= 0"]),
    ("simulate --scenario {d}/dist_nan.toml", ["dist_nan.toml:1", "value.x", "finite"]),
    ("simulate --scenario {d}/dist_kind.toml", ["dist_kind.toml", "'gust'", "step_gust"]),
    ("simulate --scenario {d}/timing.toml", ["timing.toml:3", "timing.steady_from_s"]),
    # the controller runs every n-th physics step: 300 Hz at 1 kHz would fly at 333 Hz
    ("simulate --scenario {d}/rate300.toml", ["rate300.toml:2", "key 'timing.control_rate_hz'",
                                             "(it would fly at 333.333 Hz)",
                                             "valid rates: 1000, 500, 250, 200, 125, 100, 50"]),
    ("simulate --scenario {d}/neg_duration.toml", ["neg_duration.toml:2", "key 'timing.duration_s'",
                                                  "positive number of seconds, got -5"]),
    ("simulate --scenario {d}/scn_name.toml", ["scn_name.toml:2", "scenario.name", "expected a string"]),
    ("simulate --scenario {d}/scn_table.toml", ["scn_table.toml:3", "did you mean 'timing'"]),
    ("simulate --scenario {d}/truth_typo.toml", ["truth_typo.toml:3", "did you mean 'kfx_n_s_m'"]),
    ("simulate --scenario {d}/truth_neg_drag.toml", ["truth_neg_drag.toml:2", "kfx_n_s_m", ">= 0"]),
    ("simulate --scenario {d}/not_toml.toml", ["not valid TOML"]),
    ("simulate --scenario {d}", ["is a directory"]),
    ("simulate --log {d}/not_toml.toml/x.csv", ["--log", "not a directory"]),
    # compare
    ("compare --controllers bsc,abmsc", ["unknown controller 'abmsc'", "absmc"]),
    ("compare --controllers ,", ["--controllers", "names no controller", "pid"]),
    ("compare --scenario windy", ["unknown scenario 'windy'", "nominal"]),
    ("compare --scenario nominal --plot-dir {d}/not_toml.toml", ["--plot-dir", "not a directory"]),
    # sim: nothing binds before these fail
    ("sim --speed 0", ["--speed"]),
    ("sim --speed inf", ["--speed", "finite"]),
    ("sim --speed -2", ["--speed"]),
    ("sim --duration -1", ["--duration"]),
    ("sim --duration nan", ["--duration"]),
    ("sim --api-port 70000", ["--api-port", "[0, 65535]"]),
    ("sim --gcs-remote-port 0", ["--gcs-remote-port", "[1, 65535]"]),
    ("sim --tcp-port 5760", ["--tcp-port", "px4", "--api-port"]),
    ("sim --autopilot ardupilot --api-port 1", ["--api-port", "ardupilot", "--tcp-port"]),
    ("sim --scenario nominl", ["did you mean 'nominal'"]),
    ("sim --scenario {d}/noise_neg.toml", ["noise_neg.toml:2", "noise.pos_m"]),
    ("sim --signing-key {d}/missing.key", ["missing.key", "not found", "quadlink keygen"]),
    ("sim --config {d}/missing.toml", ["missing.toml", "file not found"]),
    ("sim --config {d}", ["is a directory"]),
    ("sim --config {d}/sim_key.toml", ["sim_key.toml:3", "links.api_bind_prt", "did you mean 'api_bind_port'"]),
    ("sim --config {d}/sim_table.toml", ["sim_table.toml:2", "flght", "did you mean 'flight'"]),
    ("sim --config {d}/sim_range.toml", ["sim_range.toml:3", "flight.takeoff_alt_m", "MIS_TAKEOFF_ALT", "[0.5, 100]"]),
    ("sim --config {d}/sim_port.toml", ["sim_port.toml:3", "links.api_remote_port", "[1, 65535]"]),
    ("sim --config {d}/sim_port_hi.toml", ["sim_port_hi.toml:3", "links.gcs_bind_port"]),
    ("sim --config {d}/sim_positive.toml", ["sim_positive.toml:3", "limits.vel_max_m_s", "> 0"]),
    ("sim --config {d}/sim_autopilot.toml", ["sim_autopilot.toml:2", "unknown autopilot 'apm'", "ardupilot"]),
    ("sim --config {d}/sim_rate.toml", ["sim_rate.toml:3", "rates.api.ATTITUDE", "[0, 250]"]),
    ("sim --config {d}/sim_stream.toml", ["sim_stream.toml:3", "did you mean 'ATTITUDE'"]),
    ("sim --config {d}/sim_vfile.toml", ["sim_vfile.toml:1", "vehicle_file", "nope.toml"]),
    ("sim --config {d}/sim_lockstep.toml", ["sim_lockstep.toml:3", "timing.lockstep_hz", "1000/N"]),
    ("sim --config {d}/sim_guid.toml", ["sim_guid.toml:3", "ardupilot.guid_timeout_s", "GUID_TIMEOUT"]),
    # fly: nothing connects before these fail
    ("fly --rate 5000", ["--rate", "[10, 500]"]),
    ("fly --rate nan", ["--rate"]),
    ("fly --rate 0", ["--rate"]),
    ("fly --takeoff-alt -1", ["--takeoff-alt", "[0.3, 50]"]),
    ("fly --takeoff-alt nan", ["--takeoff-alt"]),
    ("fly --hold -1", ["--hold"]),
    ("fly --hold inf", ["--hold"]),
    ("fly --connect-timeout 0", ["--connect-timeout"]),
    ("fly --connect-timeout nan", ["--connect-timeout"]),
    ("fly --duration -5", ["--duration"]),
    ("fly --duration inf", ["--duration"]),
    ("fly --max-error 0", ["--max-error"]),
    ("fly --max-error nan", ["--max-error"]),
    ("fly --controller bsk", ["unknown controller 'bsk'", "did you mean 'bsc'"]),
    ("fly --trajectory helx", ["--trajectory", "did you mean 'helix'", "figure8"]),
    ("fly --scenario nominl", ["did you mean 'nominal'"]),
    ("fly --scenario {d}/traj_type.toml", ["traj_type.toml:3", "trajectory.radius_m"]),
    ("fly --scenario {d}/rate300.toml", ["rate300.toml:2", "timing.control_rate_hz", "333.333 Hz"]),
    ("fly --connect bogus", ["bad connection URL 'bogus'", "udpin:HOST:PORT"]),
    ("fly --connect udpin:0.0.0.0:70000", ["bad connection URL"]),
    ("fly --signing-key {d}/missing.key", ["missing.key", "quadlink keygen"]),
    ("fly --gains {d}/gains_typo.toml", ["gains_typo.toml:2", "did you mean 'c0_pos_1_s'"]),
    ("fly --switch sign --controller bsc", ["no sliding-mode switch"]),
    ("fly --log {d}/not_toml.toml/run", ["--log", "not a directory"]),
    ("fly --log {d}/not_toml.toml", ["--log", "not a directory"]),
    # demo: the bundled vehicle does not start before these fail
    ("demo --rate 5000", ["--rate", "[10, 500]"]),
    ("demo --rate nan", ["--rate"]),
    ("demo --rate 300", ["--rate: 300 Hz does not divide the physics rate 1000 Hz", "valid rates: 1000, 500"]),
    ("demo --controller bsk", ["did you mean 'bsc'"]),
    ("demo --scenario nominl", ["did you mean 'nominal'"]),
    ("demo --out {d}/not_toml.toml", ["--out", "not a directory"]),
    # plot
    ("plot {d}/nowhere", ["nowhere", "flight.csv"]),
    ("plot {d}/not_toml.toml", ["not a flight log"]),
]

# argparse-level errors (SystemExit 2 with a usage line)
ARGPARSE_CASES = [
    ("fly --setpoint rate", ["--setpoint", "invalid choice: 'rate'", "rates"]),
    ("fly --switch tan", ["--switch", "tanh"]),
    ("fly --rate fast", ["--rate", "invalid float"]),
    ("demo --setpoint thrust", ["--setpoint", "torque"]),
    ("simulate --switch sig", ["--switch", "sign"]),
    ("sim --autopilot apm", ["--autopilot", "invalid choice: 'apm'", "ardupilot"]),
    ("sim --api-port x", ["--api-port", "invalid int"]),
    ("sim --speed 2 --lockstep", ["not allowed with"]),
    ("relay --listen 127.0.0.1:0 --to 127.0.0.1:0", ["--to", "1..65535"]),
    ("relay --listen 127.0.0.1:70000 --to 127.0.0.1:1", ["--listen"]),
    ("relay --listen 127.0.0.1:0 --to 127.0.0.1:1 --loss 2", ["--loss", "[0, 1]"]),
    ("relay --listen 127.0.0.1:0 --to 127.0.0.1:1 --duplicate nan", ["--duplicate"]),
    ("relay --listen 127.0.0.1:0 --to 127.0.0.1:1 --delay -1", ["--delay", ">= 0"]),
    ("relay --listen 127.0.0.1:0 --to 127.0.0.1:1 --jitter inf", ["--jitter"]),
    ("relay --listen 127.0.0.1:0 --to 127.0.0.1:1 --seed 1.5", ["--seed", "integer"]),
    ("relay --listen 127.0.0.1:0 --to 127.0.0.1:1 --faults up", ["--faults", "to-vehicle"]),
    ("relay --listen 127.0.0.1:0", ["--to"]),
]


@pytest.fixture
def bad_files(tmp_path):
    for name, text in FILES.items():
        (tmp_path / name).write_text(text.replace("{vehicle}", str(VEHICLE)))
    return tmp_path


def _argv(line, d):
    return [a.replace("{d}", str(d)) for a in line.split()]


@pytest.mark.parametrize("line,words", CASES, ids=[c[0] for c in CASES])
def test_bad_input_exits_2_naming_the_problem(line, words, bad_files, no_sockets, capsys, monkeypatch):
    monkeypatch.chdir(bad_files)
    t0 = time.monotonic()
    rc = main(_argv(line, bad_files))
    err = capsys.readouterr().err
    assert rc == 2, err
    assert time.monotonic() - t0 < 5.0
    cmd = line.split()[0]
    assert f"quadlink {cmd}: error: " in err
    for w in words:
        assert w.replace("{d}", str(bad_files)) in err, err
    assert not list(bad_files.glob("quadlink-logs")), "nothing may be written before validation"


@pytest.mark.parametrize("line,words", ARGPARSE_CASES, ids=[c[0] for c in ARGPARSE_CASES])
def test_bad_flag_is_a_usage_error(line, words, no_sockets, capsys):
    with pytest.raises(SystemExit) as e:
        main(line.split())
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "usage:" in err
    for w in words:
        assert w in err, err


# A few as the user runs them: a real process that exits 2 at once with no traceback.
SUBPROCESS_CASES = [
    ("fly --rate 5000 --connect udpin:127.0.0.1:14540", ["quadlink fly: error: --rate"]),
    ("fly --trajectory helx", ["did you mean 'helix'"]),
    ("sim --config {d}/sim_key.toml", ["sim_key.toml:3", "did you mean 'api_bind_port'"]),
    ("sim --speed -1 --api-port 0 --gcs-port 0", ["--speed"]),
    ("demo --rate 5000", ["--rate"]),
    ("simulate --scenario {d}/traj_type.toml", ["traj_type.toml:3"]),
    ("simulate --scenario {d}/rate300.toml", ["rate300.toml:2", "timing.control_rate_hz", "valid rates"]),
    ("relay --listen 127.0.0.1:0 --to 127.0.0.1:1 --loss 7", ["--loss"]),
]


@pytest.mark.parametrize("line,words", SUBPROCESS_CASES, ids=[c[0] for c in SUBPROCESS_CASES])
def test_subprocess_exits_2_quickly(line, words, bad_files):
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "quadlink", *_argv(line, bad_files)], cwd=bad_files,
                       capture_output=True, text=True, timeout=15)
    assert r.returncode == 2, r.stderr
    assert time.monotonic() - t0 < 5.0
    assert "Traceback" not in r.stderr and r.stdout == ""
    for w in words:
        assert w in r.stderr, r.stderr


def test_sim_child_module_exits_2_on_a_bad_config(bad_files):
    r = subprocess.run([sys.executable, "-m", "quadlink.cli.sim", "--config",
                        str(bad_files / "sim_range.toml")], capture_output=True, text=True, timeout=15)
    assert r.returncode == 2 and "flight.takeoff_alt_m" in r.stderr, r.stderr
    assert "ready" not in r.stdout


# ------------------------------------------------------------------ loaders, in-process


def _error(fn, *a, **k) -> str:
    with pytest.raises(ConfigError) as e:
        fn(*a, **k)
    return str(e.value)


def test_vehicle_file_unknown_table_and_key_name_file_and_line(tmp_path):
    f = tmp_path / "v.toml"
    f.write_text('# comment\n[vehicle]\nmass_kg = 0.5\narm = 0.2\n')
    msg = _error(load_vehicle, f)
    assert f"{f}:4: key 'vehicle.arm'" in msg and "did you mean 'arm_m'" in msg
    f.write_text('[vehicel]\nmass_kg = 0.5\n')
    msg = _error(load_vehicle, f)
    assert f"{f}:1" in msg and "did you mean 'vehicle'" in msg


@pytest.mark.parametrize("line,words", [
    ("mass_kg = true", ["expected a number"]),
    ("cells = 4", ["unknown key"]),
    ("angular_drag = 3", ["expected a string"]),
    ("angular_drag = \"square\"", ["angular_drag", "'abs' or 'print'"]),
    ("izz_kg_m2 = 0.0", ["izz_kg_m2", "positive"]),
    ("kaz_nm_s2 = -1e-3", ["kaz_nm_s2", ">= 0"]),
    ("rotor_speed_max_rad_s = inf", ["finite"]),
])
def test_vehicle_values(tmp_path, line, words):
    f = tmp_path / "v.toml"
    f.write_text(f"[vehicle]\n{line}\n")
    msg = _error(load_vehicle, f)
    assert f"{f}:2" in msg, msg
    for w in words:
        assert w in msg


def test_sim_config_errors_point_at_the_line_of_the_key(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(f'vehicle_file = "{VEHICLE}"\n\n[identity]\nsystem_id = 1\ncomponent_id = 300\n')
    msg = _error(load_sim_config, f)
    assert f"{f}:5: key 'identity.component_id'" in msg and "[1, 255]" in msg
    f.write_text(f'vehicle_file = "{VEHICLE}"\n[failsafe]\noffboard_loss_timeout_s = 0.0\n')
    assert f"{f}:3" in _error(load_sim_config, f)  # COM_OF_LOSS_T's range
    f.write_text(f'vehicle_file = "{VEHICLE}"\n[battery]\ncell_full_v = 3.0\n')
    assert "cell_empty_v" in _error(load_sim_config, f)
    f.write_text(f'vehicle_file = "{VEHICLE}"\n[gains]\nmc_roll_p = 1000.0\n')
    assert f"{f}:3: key 'gains.mc_roll_p'" in _error(load_sim_config, f)
    f.write_text('vehicle_file = 3\n')
    assert "vehicle_file" in _error(load_sim_config, f)


def test_bundled_configs_pass_their_own_checks():
    cfg = load_sim_config()
    assert cfg.links.api_remote_port == 14540


SCENARIO_FILES = sorted((CONFIG_DIR / "scenarios").glob("*.toml"))


def test_every_bundled_scenario_file_is_checked():
    """The glob finds the seven shipped today (a new file is checked without a test edit)."""
    assert {"nominal", "disturbed", "unknown_drag", "disturbed_unknown_drag", "sensor_noise", "wind",
            "attitude_excite"} <= {f.stem for f in SCENARIO_FILES}


@pytest.mark.parametrize("path", SCENARIO_FILES, ids=lambda p: p.stem)
def test_every_bundled_scenario_loads_offline_and_in_the_vehicle(path):
    import math

    from quadlink.cli.sim import apply_scenario
    from sim_bridge.vehicle_config import SimConfig
    by_name, by_path = load_scenario(path.stem), load_scenario(path)
    assert by_name.name == by_path.name == path.stem
    assert by_name.timing == by_path.timing and by_name.true_vehicle == by_path.true_vehicle
    assert 0.0 < by_name.timing.steady_from_s < by_name.timing.duration_s
    for t in (0.0, 0.5 * by_name.timing.duration_s, by_name.timing.duration_s):
        r = by_name.trajectory.sample(t)
        assert all(math.isfinite(v) for v in (*r.pos_w_m, *r.vel_w_m_s, *r.acc_w_m_s2, r.yaw_rad)), t
        d = by_name.disturbance()
        assert d is None or all(math.isfinite(v) for v in d(t)), t
    vehicle = apply_scenario(SimConfig(), path.stem)   # `quadlink sim --scenario NAME`
    assert vehicle.vehicle == by_name.true_vehicle


def test_trajectory_values_are_typed_and_finite():
    assert make_trajectory({"kind": "helix", "radius_m": 2}).radius_m == 2.0
    step = make_trajectory({"kind": "step", "waypoints_w_m": [[0, 0, 1], [1, 0, 1]]})
    assert step.waypoints_w_m == ((0.0, 0.0, 1.0), (1.0, 0.0, 1.0))
    assert "[x, y, z]" in _error(make_trajectory, {"kind": "step", "waypoints_w_m": [[0, 0]]})
    assert "expected a list of 3" in _error(make_trajectory, {"kind": "hover", "pos_w_m": [0, 0]})
    assert "finite" in _error(make_trajectory, {"kind": "figure8", "size_m": float("inf")})
    assert "segment_s" in _error(make_trajectory, {"kind": "step", "segment_s": 0})


def test_disturbance_values_are_finite_numbers():
    for table, word in [({"kind": "constant", "value": [1, 2, 3, 4, 5, "x"]}, "'value'"),
                        ({"kind": "step_gust", "value": {"x": 1}, "t_start_s": "soon"}, "t_start_s"),
                        ({"kind": "random", "rms": {"x": 1}, "seed": 1.5}, "seed"),
                        ({"kind": "sines", "terms": {"x": [[1.0, float("nan")]]}}, "terms.x"),
                        ({"kind": "constant", "value": {"w": 1}}, "unknown axis"),
                        (3, "must be a table")]:
        with pytest.raises(ValueError, match=word):
            from_config(table, "f.toml:1")
    assert from_config({"kind": "step_gust", "value": {"x": 1}, "t_start_s": 2})(3.0)[0] == 1.0


def test_noise_sigmas_are_non_negative(tmp_path):
    with pytest.raises(ValueError, match="rate_rad_s"):
        NoiseSpec(rate_rad_s=-1.0)
    f = tmp_path / "n.toml"
    f.write_text("[noise]\npos_m = 0.0\nangle_rad = -0.1\n")
    with pytest.raises(ConfigError, match=r"n.toml:3: key 'noise.angle_rad'"):
        build_dataclass(NoiseSpec, {"pos_m": 0.0, "angle_rad": -0.1}, f, "noise")
