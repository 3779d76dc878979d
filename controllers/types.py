"""Value types shared by every controller.

Frames (docs/paper.md): world W is north-west-up (NWU), body B is forward-left-up (FLU), Euler angles
are ZYX (roll phi, pitch theta, yaw psi) and the rotational state is carried as Euler-angle
rates, as in the paper. Units sit in the field names. Vectors are plain tuples of floats:
on 3-element vectors numpy's per-call overhead costs 10-20x (docs/performance.md).
"""
from __future__ import annotations

from dataclasses import dataclass, field

Vec3 = tuple[float, float, float]
Vec6 = tuple[float, float, float, float, float, float]

ZERO3: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class State:
    """Full 12-state of the paper's model, in W (NWU) with ZYX Euler angles."""

    pos_w_m: Vec3
    vel_w_m_s: Vec3
    euler_rad: Vec3  # (phi, theta, psi)
    euler_rate_rad_s: Vec3  # (phi_dot, theta_dot, psi_dot), not body rates

    def is_finite(self) -> bool:
        for v in (*self.pos_w_m, *self.vel_w_m_s, *self.euler_rad, *self.euler_rate_rad_s):
            if v != v or v in (float("inf"), float("-inf")):
                return False
        return True


@dataclass(frozen=True, slots=True)
class Reference:
    """A point of the reference trajectory at one instant, in W (NWU)."""

    pos_w_m: Vec3
    vel_w_m_s: Vec3 = ZERO3
    acc_w_m_s2: Vec3 = ZERO3
    jerk_w_m_s3: Vec3 = ZERO3
    yaw_rad: float = 0.0
    yaw_rate_rad_s: float = 0.0
    yaw_acc_rad_s2: float = 0.0


@dataclass(frozen=True, slots=True)
class Diagnostics:
    """Internals worth logging. Axis order is (x, y, z, phi, theta, psi); None where a
    controller has no such quantity."""

    sliding: Vec6 | None = None
    c1_hat: Vec6 | None = None
    rho: Vec6 | None = None
    saturated: bool = False  # thrust or tilt limited this tick (adaptation frozen)
    held: bool = False  # non-finite input: last safe output repeated
    bias: Vec6 | None = None  # adaptive bias estimates [m/s^2 x3, rad/s^2 x3] (absmc-bias)


@dataclass(frozen=True, slots=True)
class Command:
    """What a controller asks for.

    thrust_n: collective thrust u1 along body z [N].
    moment_b_nm: body moments (u2, u3, u4) about FLU x, y, z [N m].
    att_d_euler_rad: desired attitude (phi_d, theta_d, psi_d) [rad].
    rate_d_b_rad_s: desired body rates (FLU p, q, r) [rad/s]: the attitude layer's virtual
        rate (eta_dot_d - gain * e, mapped through W(eta)), for rate-setpoint interfaces.
    """

    thrust_n: float
    moment_b_nm: Vec3
    att_d_euler_rad: Vec3
    rate_d_b_rad_s: Vec3
    diag: Diagnostics = field(default_factory=Diagnostics)


class NonFiniteInput(ValueError):
    """A controller was given NaN or infinity and had no earlier safe output to hold."""
