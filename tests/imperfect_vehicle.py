"""Helpers for tests/test_vehicle_imperfections*.py: the bundled vehicle as `quadlink sim
--lockstep` in a child process with some sim.toml [imperfections] (and, optionally, another
true vehicle), and a pymavlink client that flies it as a companion would and records what it
sees. No tests here."""
from __future__ import annotations

import contextlib
import math
import re
from pathlib import Path

from test_fly_support import REPO, vehicle_process
from test_vehicle_udp import HOLD, OFFBOARD, Client, mavlink, rates

NAN = float("nan")


def imperfect_config(tmp_path: Path, vehicle: dict | None = None, **imperfections) -> Path:
    """configs/sim.toml with [imperfections] keys replaced; `vehicle`: the true vehicle's keys
    that differ from configs/vehicle.toml, as sim.toml's own [vehicle] table."""
    text = (REPO / "configs" / "sim.toml").read_text()
    for key, value in imperfections.items():
        text, n = re.subn(rf"(?m)^{key}\s*=\s*[^#\n]*", f"{key} = {value} ", text)
        assert n == 1, key
    if vehicle:
        text += "\n[vehicle]\n" + "".join(f"{k} = {v}\n" for k, v in vehicle.items())
    vfile = REPO / "configs" / "vehicle.toml"
    path = tmp_path / "sim.toml"
    path.write_text(text.replace('vehicle_file = "vehicle.toml"', f'vehicle_file = "{vfile}"'))
    return path


@contextlib.contextmanager
def flying(tmp_path: Path, vehicle: dict | None = None, **imperfections):
    """A lockstep vehicle process with these imperfections and a client connected to its API
    link (the vehicle replies to whoever spoke last), at t = 0 on the ground."""
    cfg = imperfect_config(tmp_path, vehicle, **imperfections)
    with vehicle_process(None, lockstep=True, config=cfg) as (proc, port):
        api = Client()
        api.dst = ("127.0.0.1", port)
        try:
            api.send(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                                       mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
            api.wait_type("ATTITUDE", 5.0)  # streams reach us from now on
            yield api
        finally:
            api.close()


def param(api: Client, name: str) -> float:
    api.send(mavlink.MAVLink_param_request_read_message(1, 1, name.encode(), -1))
    return api.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name, 3.0,
                    f"PARAM_VALUE {name}").param_value


def set_lockstep_hz(api: Client, hz: float) -> None:
    assert api.param_set("QL_LOCKSTEP_HZ", hz).param_value == hz


def step(api: Client, setpoint, until=("ATTITUDE", "LOCAL_POSITION_NED")) -> dict:
    """One lockstep step: the messages of that step's telemetry, by type (the last of each);
    returns once every type in `until` has come. ATTITUDE is forced each step and opens it (the
    vehicle sends a step's messages in the order of its stream table, ATTITUDE before
    LOCAL_POSITION_NED); its stamp cannot tell steps apart, as time_boot_ms is truncated to
    the millisecond and two 1 ms steps can share one."""
    api.inbox.clear()
    api.send(setpoint)
    got = {}

    def see(m):
        if m.get_type() == "ATTITUDE" or "ATTITUDE" in got:
            got[m.get_type()] = m
        return all(t in got for t in until)

    api.wait(see, 2.0, f"lockstep {'/'.join(until)}")
    return got


def hover_in_offboard(api: Client, hover: float, alt_m: float = 2.5) -> None:
    """Arm, take off (NAV_TAKEOFF to Hold), then OFFBOARD holding zero rates at `hover` thrust."""
    step(api, rates(thrust=0.0))
    assert api.command(400, 1).result == mavlink.MAV_RESULT_ACCEPTED, api.texts
    assert api.command(22, 0, 0, 0, 0, 0, 0, NAN).result == mavlink.MAV_RESULT_ACCEPTED
    for _ in range(1500):
        step(api, rates(thrust=0.0))
        if "HEARTBEAT" in api.last and api.mode == HOLD and abs(api.last["LOCAL_POSITION_NED"].z + alt_m) < 0.1 \
                and abs(api.last["LOCAL_POSITION_NED"].vz) < 0.05:
            break
    else:
        raise AssertionError(f"no hold at {alt_m} m: {api.texts[-5:]}")
    for _ in range(60):
        step(api, rates(thrust=hover))
    assert api.command(176, 1, 6).result == mavlink.MAV_RESULT_ACCEPTED, api.texts
    for _ in range(150):  # HEARTBEAT says so within 1 s
        step(api, rates(thrust=hover))
        if api.mode == OFFBOARD:
            return
    raise AssertionError(f"no OFFBOARD: {api.texts[-5:]}")


def roll_from_quat(q) -> float:
    w, x, y, z = q
    return math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
