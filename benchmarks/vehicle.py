"""The bundled vehicle's inner loops in process: one `InnerLoops.update` (a 250 Hz control
tick of the vehicle) per demand kind, against one `Physics.step` (a 1 kHz physics step) in the
same run. The rate demand is what a lockstep flight with rate setpoints runs; the position
demand is takeoff, hold and land; the climb-rate demand is ArduCopter's GUIDED angle control."""
from __future__ import annotations

from .core import Row, per_call_us


def inner_loop_rows(quick: bool) -> list[Row]:
    from quadlink.base import frames
    from sim_bridge import inner
    from sim_bridge.params import VehicleParams
    from sim_bridge.physics import Physics
    p = VehicleParams()
    il = inner.InnerLoops(p.mass_kg, p.g_m_s2, p.kp_n_s2, p.cd_nm_s2, p.arm_m, p.rotor_speed_max_rad_s)
    x = (0.1, -0.2, 5.0, 0.3, 0.1, -0.05, 0.02, -0.03, 0.4, 0.01, 0.02, -0.01)
    q = frames.euler_to_quat((0.05, -0.02, 0.4))
    demands = (("position", inner.PositionDemand(pos_nwu_m=(1.0, 2.0, 5.5), yaw_rad=0.3)),
               ("attitude", inner.AttitudeDemand(q, 0.45, 0.1)),
               ("rate", inner.RateDemand((0.1, -0.2, 0.05), 0.45)),
               ("climb-rate (ArduCopter)", inner.AttitudeDemand(q, float("nan"), 0.0, 0.5)))
    n = 1000 if quick else 10000
    ph = Physics(p, x0=x)
    ph.set_command(p.mass_kg * p.g_m_s2, 0.0, 0.0, 0.0)
    phys_us, _ = per_call_us(ph.step, n)
    rows = []
    for name, d in demands:
        il.update(x, d, 0.004, False, False)  # the demand kind's first tick resets the loops
        med, spread = per_call_us(lambda: il.update(x, d, 0.004, False, False), n)
        rows.append(Row(f"vehicle inner loops, one tick: {name} demand", "us", med, spread,
                        "Physics.step (1 kHz)", phys_us, "", None))
    return rows


SECTIONS = (inner_loop_rows,)
