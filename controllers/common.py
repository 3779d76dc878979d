"""What every controller's Python face shares: the status record, the fast constructors of the
frozen records (Command, Diagnostics, State, Reference), the names of non-finite inputs for the
hold/raise error (docs/paper.md departure 8), and the switch names.

The laws' arithmetic is compiled, once per formula (controllers.kernel and the laws); its
plain-Python oracles are test code (tests/law_oracles.py).
"""
from __future__ import annotations

from dataclasses import dataclass
from math import isfinite

from .types import Command, Diagnostics, Reference, State, Vec6

SWITCHES = ("tanh", "sign")


@dataclass(frozen=True, slots=True)
class ControllerStatus:
    """A controller's internals at its last update, for logging (PX4's status records).
    Axis order (x, y, z, phi, theta, psi); None where a controller has no such quantity."""

    name: str
    updates: int
    dt_s: float  # the clamped dt of the last update
    saturated: bool
    held: bool
    omega_r_est_rad_s: float
    filter_euler_rad: tuple[float, float]  # filtered (phi_d, theta_d)
    filter_rate_rad_s: tuple[float, float]
    c1_hat: Vec6 | None = None
    c1_hat_dot: Vec6 | None = None
    rho: Vec6 | None = None
    rho_dot: Vec6 | None = None
    bias: Vec6 | None = None  # absmc-bias: the bias estimates and their derivatives
    bias_dot: Vec6 | None = None
    integrators: tuple | None = None  # PID: (vel_int x,y,z [m/s^2], rate_int p,q,r [rad/s^2])


_STATE_FIELDS = ("pos_w_m", "vel_w_m_s", "euler_rad", "euler_rate_rad_s")
_REF_FIELDS = ("pos_w_m", "vel_w_m_s", "acc_w_m_s2", "yaw_rad", "yaw_rate_rad_s", "yaw_acc_rad_s2")


def nonfinite_fields(state: State, reference: Reference) -> list[str]:
    """Names of the non-finite inputs, for the error message (slow path only)."""
    bad = []
    for prefix, obj, names in (("state", state, _STATE_FIELDS), ("reference", reference, _REF_FIELDS)):
        for n in names:
            v = getattr(obj, n)
            vals = v if isinstance(v, tuple) else (v,)
            if not all(isinstance(x, (int, float)) and isfinite(x) for x in vals):
                bad.append(f"{prefix}.{n}={v!r}")
    return bad


DIAG_OK = Diagnostics()
DIAG_SAT = Diagnostics(saturated=True)

# Fast constructors for the frozen records. A frozen dataclass __init__ sets each field through
# object.__setattr__ (about 1.6 us for a Command here), and writing the slots through their
# descriptors still costs ~0.95 us (object.__new__ and each descriptor call build argument
# tuples). Instead each record has a mutable twin with the same slots: it is created and filled
# by plain attribute stores, then given the record's class. CPython allows that `__class__`
# assignment only between classes of the same layout (it raises TypeError otherwise), and the
# result is the identical, still frozen, object in half the time (0.47 us a Command).
# A test checks that both ways build equal objects.


def _twin(cls):
    return type(f"_{cls.__name__}Slots", (), {"__slots__": cls.__slots__, "__module__": __name__})


_CommandSlots, _DiagSlots, _StateSlots, _RefSlots = map(_twin, (Command, Diagnostics, State, Reference))
if (Command.__slots__ != ("thrust_n", "moment_b_nm", "att_d_euler_rad", "rate_d_b_rad_s", "diag")
        or Diagnostics.__slots__ != ("sliding", "c1_hat", "rho", "saturated", "held", "bias")
        or State.__slots__ != ("pos_w_m", "vel_w_m_s", "euler_rad", "euler_rate_rad_s")
        or Reference.__slots__ != ("pos_w_m", "vel_w_m_s", "acc_w_m_s2", "jerk_w_m_s3", "yaw_rad",
                                   "yaw_rate_rad_s", "yaw_acc_rad_s2")):
    raise ImportError("controllers.types.Command, Diagnostics, State or Reference changed: update "
                      "new_command / new_diagnostics / new_state / new_reference in controllers/common.py")


def new_command(thrust_n, moment_b_nm, att_d_euler_rad, rate_d_b_rad_s, diag,
                _twin=_CommandSlots, _cls=Command) -> Command:
    """Command(thrust_n, moment_b_nm, att_d_euler_rad, rate_d_b_rad_s, diag), faster."""
    c = _twin()
    c.thrust_n = thrust_n
    c.moment_b_nm = moment_b_nm
    c.att_d_euler_rad = att_d_euler_rad
    c.rate_d_b_rad_s = rate_d_b_rad_s
    c.diag = diag
    c.__class__ = _cls
    return c


def new_diagnostics(sliding, c1_hat, rho, saturated, held, bias=None,
                    _twin=_DiagSlots, _cls=Diagnostics) -> Diagnostics:
    """Diagnostics(sliding, c1_hat, rho, saturated, held, bias), faster."""
    d = _twin()
    d.sliding = sliding
    d.c1_hat = c1_hat
    d.rho = rho
    d.saturated = saturated
    d.held = held
    d.bias = bias
    d.__class__ = _cls
    return d


def new_state(pos_w_m, vel_w_m_s, euler_rad, euler_rate_rad_s,
              _twin=_StateSlots, _cls=State) -> State:
    """State(pos_w_m, vel_w_m_s, euler_rad, euler_rate_rad_s), faster (simulation loops)."""
    s = _twin()
    s.pos_w_m = pos_w_m
    s.vel_w_m_s = vel_w_m_s
    s.euler_rad = euler_rad
    s.euler_rate_rad_s = euler_rate_rad_s
    s.__class__ = _cls
    return s


def new_reference(pos_w_m, vel_w_m_s, acc_w_m_s2, jerk_w_m_s3, yaw_rad, yaw_rate_rad_s,
                  yaw_acc_rad_s2, _twin=_RefSlots, _cls=Reference) -> Reference:
    """Reference(...) with every field given, faster (trajectories sampled at 1 kHz)."""
    r = _twin()
    r.pos_w_m = pos_w_m
    r.vel_w_m_s = vel_w_m_s
    r.acc_w_m_s2 = acc_w_m_s2
    r.jerk_w_m_s3 = jerk_w_m_s3
    r.yaw_rad = yaw_rad
    r.yaw_rate_rad_s = yaw_rate_rad_s
    r.yaw_acc_rad_s2 = yaw_acc_rad_s2
    r.__class__ = _cls
    return r
