"""PX4-style inner loops of the bundled vehicle: rate PID with feed-forward, quaternion
attitude P, and a position/velocity cascade for takeoff, hold and land.

Structure and laws follow PX4's multicopter libraries (v1.14):
- `RateControl`: src/lib/rate_control/rate_control.cpp. torque = P e + I + FF rate_sp
  - D angular_accel, in *normalized* torque; the integrator is frozen while landed or
  while the rotors saturate, limited to +-int_lim, and its gain shrinks for large errors.
- `AttitudeControl`: src/modules/mc_att_control/AttitudeControl/AttitudeControl.cpp.
  Reduced-attitude (thrust axis first) quaternion error, yaw weighted by `yaw_weight`,
  rate setpoint = P * 2 imag(q_e), plus the yaw-rate feed-forward about world z, limited.
  As ArduCopter (4.5+) an attitude demand may carry its own body rates instead: they are added
  as a feed-forward, turned into the vehicle's frame, and advance the desired attitude between
  setpoints (AC_AttitudeControl::input_quaternion and attitude_controller_run_quat; its input
  shaping, ATC_INPUT_TC, is not imitated).
- `PositionControl`: src/modules/mc_pos_control/PositionControl/PositionControl.cpp.
  P on position -> velocity setpoint (limited), PID on velocity -> acceleration setpoint,
  acceleration -> thrust vector through the hover thrust, tilt limited, vertical thrust
  prioritised with a horizontal margin, vertical and tracking anti-windup.
  NaN in a setpoint axis means "not controlled at this level" exactly as in PX4.

Everything here works in the model's frames (docs/paper.md): world NWU, body FLU, quaternions
(w, x, y, z) rotating FLU into NWU. Callers convert MAVLink NED/FRD through quadlink.base.frames.
Normalized torque uses the torque normalisers of ARCHITECTURE.md (kp l w_max^2 for roll and
pitch, 2 cd w_max^2 for yaw), so gains keep PX4's units and the SET_ACTUATOR_CONTROL_TARGET
path and the rate loop speak the same numbers. Normalized thrust T maps to F = T F_max.
The paper's model (eq. 8) lets the moments drive Euler-angle accelerations; at small tilt
these equal body-axis angular accelerations. The rate loop, as PX4 does with any airframe,
treats the moments as body moments and lets feedback absorb the difference.

A rate or attitude demand may carry a climb rate instead of a thrust (ArduCopter's GUIDED
angle control, mode_guided.cpp angle_control_run): the vertical loop then integrates an
altitude target from the climb rate and closes it through PositionControl's z axis, and the
collective is its vertical thrust divided by cos(tilt) (ArduPilot's angle boost).
All loops run at the vehicle's control rate (250 Hz: every 4th 1 kHz physics step); their
arithmetic (rate PID, attitude and position loops, quaternions, derivative filters) is
compiled once, in sim_bridge.inner_kernel, and the classes here hold gains and memory.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np

from quadlink.base import frames
from . import inner_kernel as IK

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
NAN = float("nan")
NAN3 = (NAN, NAN, NAN)
ZERO3 = (0.0, 0.0, 0.0)


def _g(default, lo, hi, unit, doc):
    return field(default=default, metadata={"lo": lo, "hi": hi, "unit": unit, "doc": doc})


@dataclass(frozen=True)
class InnerGains:
    """Inner-loop gains, PX4 names (as lower-case fields; the parameter is the upper-case
    name) and PX4 meanings. Defaults are PX4's, except yaw-rate P/I which are raised
    because this airframe's yaw authority (2 cd w_max^2 = 0.10 N m for Izz = 7.7e-3 kg m^2)
    gives PX4's 0.2 a time constant near 0.4 s."""

    mc_rollrate_p: float = _g(0.15, 0.0, 5.0, "1/(rad/s)", "roll rate P, normalized torque per rad/s")
    mc_rollrate_i: float = _g(0.2, 0.0, 10.0, "1/rad", "roll rate I")
    mc_rollrate_d: float = _g(0.003, 0.0, 0.1, "s/rad", "roll rate D (on measured angular acceleration)")
    mc_rollrate_ff: float = _g(0.0, 0.0, 5.0, "1/(rad/s)", "roll rate feed-forward")
    mc_pitchrate_p: float = _g(0.15, 0.0, 5.0, "1/(rad/s)", "pitch rate P")
    mc_pitchrate_i: float = _g(0.2, 0.0, 10.0, "1/rad", "pitch rate I")
    mc_pitchrate_d: float = _g(0.003, 0.0, 0.1, "s/rad", "pitch rate D")
    mc_pitchrate_ff: float = _g(0.0, 0.0, 5.0, "1/(rad/s)", "pitch rate feed-forward")
    mc_yawrate_p: float = _g(0.6, 0.0, 5.0, "1/(rad/s)", "yaw rate P")
    mc_yawrate_i: float = _g(0.2, 0.0, 10.0, "1/rad", "yaw rate I")
    mc_yawrate_d: float = _g(0.0, 0.0, 0.1, "s/rad", "yaw rate D")
    mc_yawrate_ff: float = _g(0.0, 0.0, 5.0, "1/(rad/s)", "yaw rate feed-forward")
    mc_rr_int_lim: float = _g(0.3, 0.0, 1.0, "", "roll rate integrator limit (normalized torque)")
    mc_pr_int_lim: float = _g(0.3, 0.0, 1.0, "", "pitch rate integrator limit")
    mc_yr_int_lim: float = _g(0.3, 0.0, 1.0, "", "yaw rate integrator limit")
    mc_dterm_cutoff: float = _g(30.0, 0.0, 120.0, "Hz", "low-pass on the D-term's angular acceleration (0: off)")
    mc_roll_p: float = _g(6.5, 0.0, 20.0, "1/s", "roll attitude P")
    mc_pitch_p: float = _g(6.5, 0.0, 20.0, "1/s", "pitch attitude P")
    mc_yaw_p: float = _g(2.8, 0.0, 10.0, "1/s", "yaw attitude P")
    mc_yaw_weight: float = _g(0.4, 0.0, 1.0, "", "yaw weight in the reduced-attitude error")
    mc_rollrate_max: float = _g(220.0, 1.0, 1800.0, "deg/s", "roll rate limit of the attitude loop")
    mc_pitchrate_max: float = _g(220.0, 1.0, 1800.0, "deg/s", "pitch rate limit of the attitude loop")
    mc_yawrate_max: float = _g(200.0, 1.0, 1800.0, "deg/s", "yaw rate limit of the attitude loop")
    mpc_xy_p: float = _g(0.95, 0.0, 5.0, "1/s", "horizontal position P")
    mpc_z_p: float = _g(1.0, 0.0, 5.0, "1/s", "vertical position P")
    mpc_xy_vel_p_acc: float = _g(1.8, 0.0, 10.0, "1/s", "horizontal velocity P (m/s^2 per m/s)")
    mpc_xy_vel_i_acc: float = _g(0.4, 0.0, 10.0, "1/s^2", "horizontal velocity I")
    mpc_xy_vel_d_acc: float = _g(0.2, 0.0, 2.0, "", "horizontal velocity D")
    mpc_z_vel_p_acc: float = _g(4.0, 0.0, 15.0, "1/s", "vertical velocity P")
    mpc_z_vel_i_acc: float = _g(2.0, 0.0, 10.0, "1/s^2", "vertical velocity I")
    mpc_z_vel_d_acc: float = _g(0.0, 0.0, 2.0, "", "vertical velocity D")
    mpc_xy_vel_max: float = _g(5.0, 0.1, 20.0, "m/s", "horizontal speed limit")
    mpc_z_vel_max_up: float = _g(3.0, 0.1, 8.0, "m/s", "climb rate limit")
    mpc_z_vel_max_dn: float = _g(1.5, 0.1, 4.0, "m/s", "descent rate limit")
    mpc_tiltmax_air: float = _g(45.0, 5.0, 80.0, "deg", "tilt limit of the position loop")
    mpc_thr_min: float = _g(0.12, 0.0, 0.5, "", "minimum collective thrust in the air (normalized)")
    mpc_thr_max: float = _g(1.0, 0.5, 1.0, "", "maximum collective thrust (normalized)")
    mpc_thr_xy_marg: float = _g(0.3, 0.0, 0.5, "", "horizontal thrust margin kept when vertical saturates")

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            lo, hi = f.metadata["lo"], f.metadata["hi"]
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"inner-loop gain {f.name} = {v!r} outside [{lo}, {hi}] {f.metadata['unit']}")


# --------------------------------------------------------------------------- demands
# What the autopilot asks the inner loops to track, in NWU/FLU (already converted).

@dataclass(frozen=True, slots=True)
class IdleDemand:
    """Armed on the ground, rotors at idle: no thrust, no moment."""


@dataclass(frozen=True, slots=True)
class RateDemand:
    rate_flu_rad_s: Vec3
    thrust_norm: float                # NaN when climb_up_m_s gives the vertical demand
    climb_up_m_s: float = NAN         # finite: hold this climb rate (the loops choose the thrust)
    angle_boost: bool = False         # divide thrust_norm by cos(tilt) (ArduCopter ATC_ANGLE_BOOST)


@dataclass(frozen=True, slots=True)
class AttitudeDemand:
    q_nwu: Quat
    thrust_norm: float                # NaN when climb_up_m_s gives the vertical demand
    yaw_rate_ff_rad_s: float = 0.0    # about world up (NWU), i.e. -(NED yaw rate)
    climb_up_m_s: float = NAN
    angle_boost: bool = False         # divide thrust_norm by cos(target tilt) (ATC_ANGLE_BOOST)
    # The desired attitude's own body rates (FLU, in its frame), ArduCopter's feed-forward
    # (AC_AttitudeControl::input_quaternion); PX4 takes none (zero).
    rate_ff_flu_rad_s: Vec3 = ZERO3


@dataclass(frozen=True, slots=True)
class PositionDemand:
    """Per-axis NaN = not controlled at that level (PX4 semantics). yaw NaN: hold the yaw
    at the time the demand started (or follow yaw_rate if that is finite)."""

    pos_nwu_m: Vec3 = NAN3
    vel_nwu_m_s: Vec3 = NAN3
    acc_nwu_m_s2: Vec3 = NAN3
    yaw_rad: float = NAN  # NWU yaw (psi)
    yaw_rate_rad_s: float = NAN  # NWU yaw rate
    vel_up_max_m_s: float = NAN  # overrides MPC_Z_VEL_MAX_UP when finite (takeoff speed)
    vel_dn_max_m_s: float = NAN  # overrides MPC_Z_VEL_MAX_DN when finite (land speed)


@dataclass(frozen=True, slots=True)
class TorqueDemand:
    """Direct actuator control: normalized FLU moments and normalized thrust."""

    torque_flu_norm: Vec3
    thrust_norm: float


@dataclass(frozen=True, slots=True)
class InnerStatus:
    """What the loops tracked in the last update (ATTITUDE_TARGET echoes it)."""

    q_sp_nwu: Quat = (1.0, 0.0, 0.0, 0.0)
    rate_sp_flu_rad_s: Vec3 = ZERO3
    thrust_norm: float = 0.0
    torque_flu_norm: Vec3 = ZERO3
    attitude_tracked: bool = False
    rates_tracked: bool = False


# --------------------------------------------------------------------------- quaternions
# Compiled (sim_bridge.inner_kernel); callable from Python with float tuples.

q_mul = IK.q_mul
q_conj = IK.q_conj
q_normalized = IK.q_normalized
q_canonical = IK.q_canonical  # first non-zero component positive (q and -q: the same rotation)
q_dcm_z = IK.q_dcm_z  # body z expressed in the world frame
q_from_two_vectors = IK.q_from_two_vectors
q_from_dcm_columns = IK.q_from_dcm_columns
q_rotate_inverse = IK.q_rotate_inverse  # a world vector expressed in the body frame
body_z_yaw_to_quat = IK.body_z_yaw_to_quat  # PX4 bodyzToAttitude, NWU


def _f3(v) -> Vec3:
    """A float 3-tuple (one compiled variant, whatever numbers a demand carried)."""
    return (float(v[0]), float(v[1]), float(v[2]))


def _f4(v) -> Quat:
    return (float(v[0]), float(v[1]), float(v[2]), float(v[3]))


def _clamp(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


# --------------------------------------------------------------------------- the loops

class RateControl:
    """Body-rate PID with feed-forward -> normalized torque (PX4 RateControl; the arithmetic
    is `inner_kernel.rate_control`, compiled)."""

    def __init__(self):
        self._g = np.array((0.0,) * 12 + (0.3,) * 3)  # P, I, D, FF, integrator limits
        self._int = np.zeros(3)

    def set_gains(self, p: Vec3, i: Vec3, d: Vec3, ff: Vec3, int_lim: Vec3) -> None:
        self._g[:] = (*p, *i, *d, *ff, *int_lim)

    integral = property(lambda self: self._int.tolist())

    def reset(self) -> None:
        self._int[:] = 0.0

    def update(self, rate: Vec3, rate_sp: Vec3, ang_accel: Vec3, dt: float,
               landed: bool, saturated: bool) -> Vec3:
        f = float  # (floats: one compiled variant, whatever the demand carried)
        return IK.rate_control((f(rate[0]), f(rate[1]), f(rate[2])),
                               (f(rate_sp[0]), f(rate_sp[1]), f(rate_sp[2])),
                               (f(ang_accel[0]), f(ang_accel[1]), f(ang_accel[2])), f(dt),
                               bool(landed or saturated), self._g, self._int)

    def update_floats(self, rate: Vec3, rate_sp: Vec3, ang_accel: Vec3, dt: float, frozen: bool) -> Vec3:
        """`update` for callers whose vectors are float tuples already (the glue, per tick)."""
        return IK.rate_control(rate, rate_sp, ang_accel, dt, frozen, self._g, self._int)


class AttitudeControl:
    """Quaternion attitude P with reduced-attitude yaw weighting (PX4 AttitudeControl; the
    arithmetic is `inner_kernel.attitude_control`, compiled)."""

    def __init__(self):
        self._g = np.zeros(IK.N_AG)
        self.set_gains((6.5, 6.5, 2.8), 0.4, (math.radians(220.0),) * 3)

    def set_gains(self, p: Vec3, yaw_weight: float, rate_limit: Vec3) -> None:
        self.p, self.rate_limit = p, rate_limit
        self.yaw_weight = yaw_weight if p[2] > 0.0 else 0.0
        self._g[:] = (*p, self.yaw_weight, *rate_limit)

    def update(self, q: Quat, qd: Quat, yawspeed_ff: float, rate_ff: Vec3 = ZERO3) -> Vec3:
        """The body-rate setpoint (FLU). `rate_ff`: the desired attitude's body rates, added
        as ArduCopter's attitude_controller_run_quat adds its target's: turned from qd's frame
        into the vehicle's, after the limit on the error's part, each itself limited."""
        r = IK.attitude_control(_f4(q), _f4(qd), float(yawspeed_ff), self._g)
        if rate_ff == ZERO3:
            return r
        lim = self.rate_limit
        ff = q_rotate_inverse(_f4(q), q_rotate_inverse(q_conj(_f4(qd)), _f3(rate_ff)))
        return tuple(r[k] + _clamp(ff[k], -lim[k], lim[k]) for k in range(3))


class PositionControl:
    """Position P -> velocity PID -> thrust vector, NWU, normalized thrust (PX4 PositionControl;
    the arithmetic is `inner_kernel.position_control`, compiled)."""

    def __init__(self, hover_thrust: float, g: float):
        self.hover = hover_thrust
        self.g = g
        self._mem = np.zeros(IK.N_PM)  # integrator, last setpoints (inner_kernel.PM_*)
        self.set_gains(InnerGains())
        self.reset()

    def set_gains(self, gn: InnerGains) -> None:
        self.thr_min = gn.mpc_thr_min
        self.thr_max = gn.mpc_thr_max
        g = np.empty(IK.N_PG)
        g[IK.PG_POS_P:IK.PG_POS_P + 3] = (gn.mpc_xy_p, gn.mpc_xy_p, gn.mpc_z_p)
        g[IK.PG_VEL_P:IK.PG_VEL_P + 3] = (gn.mpc_xy_vel_p_acc, gn.mpc_xy_vel_p_acc, gn.mpc_z_vel_p_acc)
        g[IK.PG_VEL_I:IK.PG_VEL_I + 3] = (gn.mpc_xy_vel_i_acc, gn.mpc_xy_vel_i_acc, gn.mpc_z_vel_i_acc)
        g[IK.PG_VEL_D:IK.PG_VEL_D + 3] = (gn.mpc_xy_vel_d_acc, gn.mpc_xy_vel_d_acc, gn.mpc_z_vel_d_acc)
        g[IK.PG_VEL_XY_MAX] = gn.mpc_xy_vel_max
        g[IK.PG_VEL_UP_MAX] = gn.mpc_z_vel_max_up
        g[IK.PG_VEL_DN_MAX] = gn.mpc_z_vel_max_dn
        g[IK.PG_TILT_MAX] = math.radians(gn.mpc_tiltmax_air)
        g[IK.PG_THR_MIN] = gn.mpc_thr_min
        g[IK.PG_THR_MAX] = gn.mpc_thr_max
        g[IK.PG_THR_XY_MARG] = gn.mpc_thr_xy_marg
        g[IK.PG_HOVER] = self.hover
        g[IK.PG_G] = self.g
        self._g = g

    def reset(self) -> None:
        self._mem[:] = 0.0
        self._mem[IK.PM_VEL_SP:IK.PM_VEL_SP + 3] = NAN

    @property
    def vel_int(self) -> np.ndarray:
        """The velocity integrator [m/s^2], NWU (a view: writes reach the loop)."""
        return self._mem[IK.PM_VEL_INT:IK.PM_VEL_INT + 3]

    vel_sp = property(lambda self: tuple(self._mem[IK.PM_VEL_SP:IK.PM_VEL_SP + 3].tolist()))
    acc_sp = property(lambda self: tuple(self._mem[IK.PM_ACC_SP:IK.PM_ACC_SP + 3].tolist()))

    def update(self, pos: Vec3, vel: Vec3, vel_dot: Vec3, d: PositionDemand, dt: float) -> Vec3:
        """Returns the normalized thrust vector in NWU (its norm is the collective thrust)."""
        return self.update_axes(pos, vel, vel_dot, d.pos_nwu_m, d.vel_nwu_m_s, d.acc_nwu_m_s2,
                                d.vel_up_max_m_s, d.vel_dn_max_m_s, dt)

    def update_axes(self, pos: Vec3, vel: Vec3, vel_dot: Vec3, pos_sp: Vec3, vel_sp: Vec3,
                    acc_sp: Vec3, vel_up_max: float, vel_dn_max: float, dt: float) -> Vec3:
        """`update` with the demand's fields as arguments (no demand record built per tick)."""
        return IK.position_control(_f3(pos), _f3(vel), _f3(vel_dot), _f3(pos_sp), _f3(vel_sp),
                                   _f3(acc_sp), float(vel_up_max), float(vel_dn_max), float(dt),
                                   self._g, self._mem)


def _angle_boosted(thrust: float, x, cos_tilt_target: float) -> float:
    """ArduCopter's angle boost (AC_AttitudeControl_Multi::get_throttle_boosted): throttle /
    cos(tilt of the attitude target), faded out when the vehicle itself is near inverted."""
    cos_tilt = math.cos(x[6]) * math.cos(x[7])
    inverted_factor = _clamp(10.0 * cos_tilt, 0.0, 1.0)
    return min(1.0, thrust * inverted_factor / _clamp(cos_tilt_target, 0.1, 1.0))


class InnerLoops:
    """Glue: runs the loop a demand needs and returns (thrust_n, moment_flu_nm).

    Owns the gains, the torque/thrust normalisers of ARCHITECTURE.md, the D-term filter and
    the yaw hold; resets integrators while landed, on a change of demand kind, and on
    `reset()` (disarm). A non-finite output falls back to zero torque and the last finite
    thrust and is counted in `nonfinite_outputs`.
    """

    def __init__(self, mass_kg: float, g_m_s2: float, kp_n_s2: float, cd_nm_s2: float,
                 arm_m: float, rotor_max_rad_s: float, gains: InnerGains | None = None):
        w2 = rotor_max_rad_s ** 2
        IK.warm()
        self.thrust_max_n = 4.0 * kp_n_s2 * w2
        self.torque_norm_nm = (kp_n_s2 * arm_m * w2, kp_n_s2 * arm_m * w2, 2.0 * cd_nm_s2 * w2)
        self.hover_thrust = mass_kg * g_m_s2 / self.thrust_max_n
        self.g = g_m_s2
        self.rate = RateControl()
        self.att = AttitudeControl()
        self.pos = PositionControl(self.hover_thrust, g_m_s2)
        self.status = InnerStatus()
        self.nonfinite_outputs = 0
        self.set_gains(gains or InnerGains())
        self.reset()

    def set_gains(self, gn: InnerGains) -> None:
        self.gains = gn
        self._dterm_cutoff_hz = float(gn.mc_dterm_cutoff)
        self.rate.set_gains((gn.mc_rollrate_p, gn.mc_pitchrate_p, gn.mc_yawrate_p),
                            (gn.mc_rollrate_i, gn.mc_pitchrate_i, gn.mc_yawrate_i),
                            (gn.mc_rollrate_d, gn.mc_pitchrate_d, gn.mc_yawrate_d),
                            (gn.mc_rollrate_ff, gn.mc_pitchrate_ff, gn.mc_yawrate_ff),
                            (gn.mc_rr_int_lim, gn.mc_pr_int_lim, gn.mc_yr_int_lim))
        self.att.set_gains((gn.mc_roll_p, gn.mc_pitch_p, gn.mc_yaw_p), gn.mc_yaw_weight,
                           (math.radians(gn.mc_rollrate_max), math.radians(gn.mc_pitchrate_max),
                            math.radians(gn.mc_yawrate_max)))
        self.pos.set_gains(gn)

    def reset(self) -> None:
        self.rate.reset()
        self.pos.reset()
        self._kind = None
        self._yaw_hold = NAN
        self._z_target = NAN
        self._att_demand, self._q_adv = None, (1.0, 0.0, 0.0, 0.0)
        self._st = np.zeros(IK.N_ST)  # derivative filters (inner_kernel.filter_derivatives)
        self._last_thrust_n = 0.0
        self.status = InnerStatus()

    def update(self, x, demand, dt: float, landed: bool, saturated: bool):
        """x: the 12-state (NWU, ZYX Euler, Euler rates). Returns (thrust_n, moment_flu_nm)."""
        dt = _clamp(dt, 1e-4, 0.05)
        climb = getattr(demand, "climb_up_m_s", NAN)
        kind = (type(demand), math.isfinite(climb))
        if kind != self._kind:
            self.rate.reset()
            self.pos.reset()
            self._yaw_hold = NAN
            self._z_target = NAN
            if kind[1] and self._kind is not None:
                self._init_vertical(x)
            self._kind = kind
        euler = (x[6], x[7], x[8])
        rate = IK.filter_derivatives(x if type(x) is tuple else tuple(float(v) for v in x),
                                     float(dt), self._dterm_cutoff_hz, self._st)
        if landed:
            self.rate.reset()
            self.pos.vel_int[:] = 0.0
        if isinstance(demand, IdleDemand):
            self.status = InnerStatus()
            return self._out(0.0, ZERO3)
        if isinstance(demand, TorqueDemand):
            self.status = InnerStatus(thrust_norm=demand.thrust_norm, torque_flu_norm=demand.torque_flu_norm)
            return self._out(demand.thrust_norm, demand.torque_flu_norm)
        q = frames.euler_to_quat(euler)
        att_tracked, rate_ff = True, ZERO3
        if isinstance(demand, RateDemand):
            rate_sp, thrust, q_sp, att_tracked = _f3(demand.rate_flu_rad_s), demand.thrust_norm, q, False
            if math.isfinite(climb):
                thrust = self._climb_thrust(x, climb, dt)
            elif demand.angle_boost:
                thrust = _angle_boosted(thrust, x, q_dcm_z(q)[2])
        else:
            if isinstance(demand, AttitudeDemand):
                q_sp, thrust, yff = demand.q_nwu, demand.thrust_norm, demand.yaw_rate_ff_rad_s
                rate_ff = demand.rate_ff_flu_rad_s
                if rate_ff != ZERO3:
                    q_sp = self._advanced(demand, rate_ff, dt)
                if math.isfinite(climb):
                    thrust = self._climb_thrust(x, climb, dt)
                elif demand.angle_boost:
                    thrust = _angle_boosted(thrust, x, q_dcm_z(q_sp)[2])
            else:
                thr = self.pos.update((x[0], x[1], x[2]), (x[3], x[4], x[5]), self._vel_dot, demand, dt)
                thrust = math.sqrt(thr[0] ** 2 + thr[1] ** 2 + thr[2] ** 2)
                yaw, yff = demand.yaw_rad, demand.yaw_rate_rad_s
                if not math.isnan(yaw):
                    self._yaw_hold = yaw  # held when a later setpoint leaves yaw out
                elif math.isfinite(yff):
                    yaw = x[8]  # yaw-rate control: no yaw error, feed-forward only
                    self._yaw_hold = NAN
                else:
                    if math.isnan(self._yaw_hold):
                        self._yaw_hold = x[8]
                    yaw = self._yaw_hold
                if not math.isfinite(yff):
                    yff = 0.0
                q_sp = body_z_yaw_to_quat(thr, yaw)
            rate_sp = self.att.update(q, q_sp, yff, rate_ff)
        torque = self.rate.update_floats(rate, rate_sp, self._ang_acc, float(dt), bool(landed or saturated))
        self.status = InnerStatus(q_sp_nwu=q_sp, rate_sp_flu_rad_s=rate_sp, thrust_norm=thrust,
                                  torque_flu_norm=torque, attitude_tracked=att_tracked,
                                  rates_tracked=True)
        return self._out(thrust, torque)

    def _advanced(self, demand: AttitudeDemand, rate_ff: Vec3, dt: float) -> Quat:
        """The desired attitude turned on by its own body rate since the setpoint came, as
        ArduCopter's input_quaternion advances it every loop until the next one."""
        if demand is not self._att_demand:
            self._att_demand, self._q_adv = demand, _f4(demand.q_nwu)
            return self._q_adv
        w = math.sqrt(rate_ff[0] ** 2 + rate_ff[1] ** 2 + rate_ff[2] ** 2)
        s = math.sin(0.5 * w * dt) / w
        turn = (math.cos(0.5 * w * dt), rate_ff[0] * s, rate_ff[1] * s, rate_ff[2] * s)
        self._q_adv = q_normalized(q_mul(self._q_adv, turn))
        return self._q_adv

    Z_LEASH_M = 0.5     # the altitude target stays this close to the vehicle (no wind-up)
    CLIMB_ACC_M_S2 = 2.5  # the climb-rate demand is shaped to this acceleration (ArduPilot: PILOT_ACCEL_Z)

    def _climb_thrust(self, x, climb_up_m_s: float, dt: float) -> float:
        """Collective for a climb-rate demand: the climb rate shaped to CLIMB_ACC_M_S2, an
        altitude target integrated from it, PositionControl's z loop on both, divided by
        cos(tilt) (the angle boost) -- ArduPilot's set_pos_target_U_from_climb_rate."""
        z = x[2]
        if math.isnan(self._z_target):
            self._z_target, self._climb_shaped = z, x[5]
        step = self.CLIMB_ACC_M_S2 * dt
        dv = _clamp(climb_up_m_s - self._climb_shaped, -step, step)
        self._climb_shaped += dv
        v = self._climb_shaped
        self._z_target = _clamp(self._z_target + v * dt, z - self.Z_LEASH_M, z + self.Z_LEASH_M)
        thr = self.pos.update_axes((x[0], x[1], x[2]), (x[3], x[4], x[5]), self._vel_dot,
                                   (NAN, NAN, self._z_target), (NAN, NAN, v), (NAN, NAN, dv / dt),
                                   NAN, NAN, dt)
        cos_tilt = max(0.5, math.cos(x[6]) * math.cos(x[7]))
        return _clamp(thr[2] / cos_tilt, self.pos.thr_min, self.pos.thr_max)

    def _init_vertical(self, x) -> None:
        """Entering climb-rate control from another demand: start the vertical integrator at
        the thrust the vehicle has now, so the switch does not jolt (ArduPilot init_U_controller)."""
        thr_z = self._last_thrust_n / self.thrust_max_n * max(0.5, math.cos(x[6]) * math.cos(x[7]))
        self.pos.vel_int[2] = _clamp(thr_z * self.g / self.hover_thrust - self.g, -self.g, self.g)

    @property
    def _ang_acc(self) -> Vec3:
        return tuple(self._st[IK.ST_ANG_ACC:IK.ST_ANG_ACC + 3].tolist())

    @property
    def _vel_dot(self) -> Vec3:
        return tuple(self._st[IK.ST_VEL_DOT:IK.ST_VEL_DOT + 3].tolist())

    def _out(self, thrust_norm: float, torque_norm: Vec3):
        thrust_n = thrust_norm * self.thrust_max_n
        m = (torque_norm[0] * self.torque_norm_nm[0], torque_norm[1] * self.torque_norm_nm[1],
             torque_norm[2] * self.torque_norm_nm[2])
        if not math.isfinite(thrust_n + m[0] + m[1] + m[2]) and not (  # one test for the common case
                math.isfinite(thrust_n) and all(math.isfinite(v) for v in m)):
            self.nonfinite_outputs += 1
            return self._last_thrust_n, ZERO3
        self._last_thrust_n = thrust_n
        return thrust_n, m
