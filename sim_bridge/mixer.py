"""Rotor mixing (paper eqs. 3-7 with docs/paper.md departure 4: roll/pitch use kp*l) and its inverse.

    u1 = kp (w1^2 + w2^2 + w3^2 + w4^2)
    u2 = kp l (w4^2 - w2^2)
    u3 = kp l (w3^2 - w1^2)
    u4 = cd (w2^2 + w4^2 - w1^2 - w3^2)
    omega_r = w1 - w2 + w3 - w4
"""
from __future__ import annotations

from math import sqrt

from .kernel import mix as _mix
from .params import VehicleParams


def rotor_speeds_sq(u1: float, u2: float, u3: float, u4: float, p: VehicleParams):
    """Inverse mixing: the squared rotor speeds [rad^2/s^2] that give (u1..u4), unclipped."""
    a = u1 / p.kp_n_s2
    kl = p.kp_n_s2 * p.arm_m
    b = u2 / kl
    c = u3 / kl
    dd = u4 / p.cd_nm_s2
    s24 = 0.5 * (a + dd)
    s13 = 0.5 * (a - dd)
    return (0.5 * (s13 - c), 0.5 * (s24 - b), 0.5 * (s13 + c), 0.5 * (s24 + b))


def forces_from_speeds_sq(w_sq, p: VehicleParams):
    """Forward mixing: (u1, u2, u3, u4, omega_r) from squared rotor speeds."""
    w1, w2, w3, w4 = w_sq
    kp, kl, cd = p.kp_n_s2, p.kp_n_s2 * p.arm_m, p.cd_nm_s2
    wr = sqrt(w1) - sqrt(w2) + sqrt(w3) - sqrt(w4)
    return (kp * (w1 + w2 + w3 + w4), kl * (w4 - w2), kl * (w3 - w1),
            cd * (w2 + w4 - w1 - w3), wr)


def mix(u1: float, u2: float, u3: float, u4: float, p: VehicleParams):
    """Command -> what the rotors really give: invert, clip each w_i^2 to [0, w_max^2],
    mix forward. Returns ((u1, u2, u3, u4, omega_r), saturated).

    The compiled `kernel.mix` (the one the physics uses), with `rotor_speeds_sq` and
    `forces_from_speeds_sq` as its plain reference (tests/test_model.py)."""
    kp = p.kp_n_s2
    *u, sat = _mix(float(u1), float(u2), float(u3), float(u4), kp, kp * p.arm_m, p.cd_nm_s2,
                   p.rotor_speed_max_rad_s ** 2)
    return tuple(u), sat
