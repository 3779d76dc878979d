"""`--setpoint position`: the reference itself (position, velocity, acceleration, yaw) for the
autopilot's own position controller, the baseline the laws are measured against on PX4."""
from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from test_fly_support import fly_config, vehicle_process

import controllers
from controllers.params import ModelParams
from controllers.types import Reference, State
from quadlink.companion.messages import Target
from quadlink.companion.offboard import fly
from quadlink.companion.setpoints import TYPEMASK_PVA_YAW, TYPEMASK_VELOCITY_YAW, SetpointEncoder, ThrustScale


def _encoder():
    return SetpointEncoder("position", Target(1, 1), ThrustScale(10.0, 0.5))


def test_position_setpoint_is_the_reference_in_ned():
    """NWU (x, y, z) -> NED (x, -y, -z) for position, velocity and acceleration; yaw negated;
    only the yaw rate ignored. The neutral setpoint is zero velocity at the current heading."""
    ref = Reference((1.0, 2.0, 3.0), (0.1, 0.2, 0.3), (0.01, 0.02, 0.03), yaw_rad=0.4)
    enc = _encoder()
    cmd = controllers.make_controller("pid", ModelParams()).update(
        State((0.0,) * 3, (0.0,) * 3, (0.0,) * 3, (0.0,) * 3), ref, 0.01)
    msg, values = enc.encode(cmd, reference=ref)
    assert msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and msg.type_mask == TYPEMASK_PVA_YAW
    assert msg.coordinate_frame == mavlink2.MAV_FRAME_LOCAL_NED
    got = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, msg.afx, msg.afy, msg.afz, msg.yaw)
    assert got == pytest.approx((1.0, -2.0, -3.0, 0.1, -0.2, -0.3, 0.01, -0.02, -0.03, -0.4))
    assert values[:4] == pytest.approx((1.0, -2.0, -3.0, -0.4)) and math.isnan(values[4])
    n = enc.neutral(0.4)
    assert n.type_mask == TYPEMASK_VELOCITY_YAW and (n.vx, n.vy, n.vz) == (0.0, 0.0, 0.0)
    assert n.yaw == pytest.approx(-0.4)
    with pytest.raises(ValueError, match="reference"):
        enc.encode(cmd)


def test_the_bundled_vehicle_flies_the_helix_on_its_own_position_controller(tmp_path):
    """A lockstep flight at position setpoints completes, the setpoints it sent are the
    reference (NED) row for row, and the vehicle's own position loop holds the helix within
    10 cm steady (the laws on it: a few mm)."""
    with vehicle_process("nominal") as (_, port):
        res = fly(fly_config(port, tmp_path, controller="pid", setpoint="position", duration_s=12.0))
    m, log = res.metrics, res.log
    print(f"\nposition setpoints: steady RMS {1e3 * m['steady_rms_error_m']:.1f} mm; sent {m['sent']}")
    assert res.exit_code == 0 and m["sent"] == {"setpoint": "position"}
    sent = np.column_stack([log["sp_0"], log["sp_1"], log["sp_2"]])
    ref_ned = np.column_stack([log["x_ref"], -log["y_ref"], -log["z_ref"]])
    ok = np.all(np.isfinite(sent), axis=1)
    assert ok.mean() > 0.95 and np.allclose(sent[ok], ref_ned[ok], atol=1e-9)
    assert m["steady_rms_error_m"] < 0.10
    from quadlink.offline.report import sent_note
    assert "own position controller" in sent_note(m)
