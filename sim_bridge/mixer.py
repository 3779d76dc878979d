"""Rotor mixing (paper eqs. 3-7 with docs/paper.md departure 4: roll/pitch use kp*l) and its inverse.

    u1 = kp (w1^2 + w2^2 + w3^2 + w4^2)
    u2 = kp l (w4^2 - w2^2)
    u3 = kp l (w3^2 - w1^2)
    u4 = cd (w2^2 + w4^2 - w1^2 - w3^2)
    omega_r = w1 - w2 + w3 - w4
"""
from __future__ import annotations

from .kernel import mix as _mix
from .params import VehicleParams


def mix(u1: float, u2: float, u3: float, u4: float, p: VehicleParams):
    """Command -> what the rotors really give: invert, clip each w_i^2 to [0, w_max^2],
    mix forward. Returns ((u1, u2, u3, u4, omega_r), saturated).

    The compiled `kernel.mix` (the one the physics uses); its plain-Python reference is test
    code (tests/law_oracles.py: rotor_speeds_sq, forces_from_speeds_sq; tests/test_model.py)."""
    kp = p.kp_n_s2
    *u, sat = _mix(float(u1), float(u2), float(u3), float(u4), kp, kp * p.arm_m, p.cd_nm_s2,
                   p.rotor_speed_max_rad_s ** 2)
    return tuple(u), sat
