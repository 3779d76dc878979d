"""Rotor mixing (paper eqs. 3-7 with SPEC.md departure 4: roll/pitch use kp*l) and its inverse.

    u1 = kp (w1^2 + w2^2 + w3^2 + w4^2)
    u2 = kp l (w4^2 - w2^2)
    u3 = kp l (w3^2 - w1^2)
    u4 = cd (w2^2 + w4^2 - w1^2 - w3^2)
    omega_r = w1 - w2 + w3 - w4
"""
from __future__ import annotations

from math import sqrt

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

    `rotor_speeds_sq` and `forces_from_speeds_sq` written out (same arithmetic): the vehicle
    and the offline loop call this once per control tick."""
    kp = p.kp_n_s2
    kl = kp * p.arm_m
    cd = p.cd_nm_s2
    top = p.rotor_speed_max_rad_s ** 2
    a = u1 / kp
    b = u2 / kl
    c = u3 / kl
    dd = u4 / cd
    s24 = 0.5 * (a + dd)
    s13 = 0.5 * (a - dd)
    w1 = 0.5 * (s13 - c)
    w2 = 0.5 * (s24 - b)
    w3 = 0.5 * (s13 + c)
    w4 = 0.5 * (s24 + b)
    sat = False
    if w1 < 0.0 or w1 > top:
        w1 = 0.0 if w1 < 0.0 else top
        sat = True
    if w2 < 0.0 or w2 > top:
        w2 = 0.0 if w2 < 0.0 else top
        sat = True
    if w3 < 0.0 or w3 > top:
        w3 = 0.0 if w3 < 0.0 else top
        sat = True
    if w4 < 0.0 or w4 > top:
        w4 = 0.0 if w4 < 0.0 else top
        sat = True
    wr = sqrt(w1) - sqrt(w2) + sqrt(w3) - sqrt(w4)
    return (kp * (w1 + w2 + w3 + w4), kl * (w4 - w2), kl * (w3 - w1),
            cd * (w2 + w4 - w1 - w3), wr), sat
