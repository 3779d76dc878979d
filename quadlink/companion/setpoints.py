"""Setpoints: a controller's Command as one MAVLink setpoint message, and the scales that the
autopilot's parameters give it.

Setpoint levels (ARCHITECTURE.md "Conventions on the wire"):
  rates     SET_ATTITUDE_TARGET, type_mask 128 (ignore attitude): FRD body rates from the
            attitude layer's virtual rate, normalized thrust T = F / F_max,
            F_max = m g / hover thrust (PX4 MPC_THR_HOVER, ArduPilot MOT_THST_HOVER; ArduPilot
            only once GUID_OPTIONS bit 3 makes thrust thrust, and times cos(tilt) when
            ATC_ANGLE_BOOST would divide it by that).
  attitude  SET_ATTITUDE_TARGET: the FRD->NED quaternion of the desired attitude and the same
            T. PX4 ignores the roll and pitch rates of an attitude setpoint (its receiver keeps
            only the yaw rate, as yaw_sp_move_rate) and its attitude loop is a P on the
            quaternion error, rate_sp = K e: sent plain (type_mask 7), the attitude lags the
            desired one by its rate over K, and that lag is an error the law never sees
            coming (absmc-ext's adaptive gain climbs on it until the loop oscillates). So for
            an autopilot with such a loop (`attitude_lead_s`: 1/K per axis, PX4 MC_ROLL_P,
            MC_PITCH_P) the desired attitude is led by its own body rate w_ff, turned by
            (sqrt(1 - |v|^2 / 4), v / 2) with v = w_ff / K, and the yaw rate goes as PX4's yaw
            feed-forward (type_mask 3): the P loop then gives rate_sp = w_ff + K (q_d - q), the
            law's attitude layer (lead_attitude). ArduCopter (4.5+) takes the rates itself:
            an autopilot whose profile says `attitude_rates = "body"` gets all three FRD body
            rates W(eta_d) eta_dot_d beside the attitude (type_mask 0), limited as rate setpoints
            are, which its attitude loop feeds forward (AC_AttitudeControl::input_quaternion).
  torque    SET_ACTUATOR_CONTROL_TARGET group 0: controls[0..2] = FRD moments divided by
            (kp l w_max^2, kp l w_max^2, 2 cd w_max^2), controls[3] = T: the paper's full
            attitude laws in the companion. The bundled vehicle as PX4 only (PX4 ignores
            group-0 actuator controls in offboard since v1.13; ArduPilot has no such input).
  position  SET_POSITION_TARGET_LOCAL_NED: the reference's position, velocity, acceleration
            and yaw (NED), for the autopilot's own position controller to fly: the baseline
            the laws are measured against. The law still runs (and is logged) but is not sent.

Every float is checked: a non-finite one never leaves the process (NonFiniteSetpoint; the loop
sends the last safe setpoint instead). Body rates are limited to the autopilot's
QL_SP_RATE_MAX (counted: rate_saturations).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

from pymavlink.dialects.v20 import common as mavlink2

from controllers.params import ModelParams
from controllers.types import Command

from quadlink.base import frames
from quadlink.companion.messages import Target
from quadlink.companion.missionconfig import SETPOINT_LEVELS

# SET_POSITION_TARGET_LOCAL_NED: position, velocity, acceleration and yaw (yaw rate ignored)
TYPEMASK_PVA_YAW = mavlink2.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
# ... velocity and yaw only: the neutral setpoint of the position level (hover where it is)
TYPEMASK_VELOCITY_YAW = (mavlink2.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink2.POSITION_TARGET_TYPEMASK_Y_IGNORE
                         | mavlink2.POSITION_TARGET_TYPEMASK_Z_IGNORE | mavlink2.POSITION_TARGET_TYPEMASK_AX_IGNORE
                         | mavlink2.POSITION_TARGET_TYPEMASK_AY_IGNORE | mavlink2.POSITION_TARGET_TYPEMASK_AZ_IGNORE
                         | mavlink2.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
TYPEMASK_IGNORE_RATES = 0b0000_0111  # ATTITUDE_TARGET_TYPEMASK_BODY_{ROLL,PITCH,YAW}_RATE_IGNORE
TYPEMASK_IGNORE_ATTITUDE = 0b1000_0000  # ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
TYPEMASK_IGNORE_ROLL_PITCH_RATES = 0b0000_0011  # the yaw rate is the attitude's feed-forward
TYPEMASK_ATTITUDE_AND_RATES = 0  # attitude, its three body rates and thrust (ArduCopter)


class NonFiniteSetpoint(ValueError):
    """A setpoint with NaN or infinity was about to be sent (it was not)."""


@dataclass(frozen=True)
class ThrustScale:
    """How a collective force maps to the autopilot's normalized thrust."""

    thrust_max_n: float  # F_max = m g / hover_thrust
    hover_thrust: float

    def normalize(self, thrust_n: float) -> float:
        t = thrust_n / self.thrust_max_n
        return 0.0 if t < 0.0 else 1.0 if t > 1.0 else t


@dataclass(frozen=True)
class TorqueScale:
    """Divisors for FRD moments on the torque path: (kp l w^2, kp l w^2, 2 cd w^2) [N m]."""

    roll_nm: float
    pitch_nm: float
    yaw_nm: float

    @classmethod
    def from_rotor(cls, kp_n_s2: float, cd_nm_s2: float, arm_m: float, rot_max_rad_s: float):
        w2 = rot_max_rad_s ** 2
        return cls(kp_n_s2 * arm_m * w2, kp_n_s2 * arm_m * w2, 2.0 * cd_nm_s2 * w2)


def _check(values, what: str) -> None:
    for v in values:
        if not math.isfinite(v):
            raise NonFiniteSetpoint(f"{what} setpoint has a non-finite value: {tuple(values)!r}")


class SetpointEncoder:
    """controllers.types.Command -> one MAVLink setpoint message, checking every float."""

    def __init__(self, level: str, target: Target, thrust: ThrustScale,
                 torque: TorqueScale | None = None, clock_ms=None, cancel_angle_boost: bool = False,
                 attitude_lead_s: tuple[float, float] | None = None, attitude_body_rates: bool = False):
        if level not in SETPOINT_LEVELS:
            raise ValueError(f"unknown setpoint level {level!r}; valid: {', '.join(SETPOINT_LEVELS)}")
        if level == "torque" and torque is None:
            raise ValueError("torque setpoints need the vehicle's rotor constants (TorqueScale)")
        _check((thrust.thrust_max_n, thrust.hover_thrust), "thrust scale")
        self.level = level
        self.target = target
        self.thrust = thrust
        self.torque = torque
        self._clock_ms = clock_ms or (lambda: 0)
        # The autopilot's body-rate limit (QL_SP_RATE_MAX, PX4 MC_*RATE_MAX): a documented
        # limit on the controller's output, not on received input. Counted (rate_saturations).
        self.rate_limit_rad_s = math.inf
        self.rate_saturations = 0
        # ArduCopter divides GUIDED thrust by cos(tilt of its attitude target) (ATC_ANGLE_BOOST):
        # multiplying by the same cosine sends the collective the controller meant.
        self.cancel_angle_boost = cancel_angle_boost
        # Attitude setpoints: 1/K of the autopilot's roll and pitch attitude P [s], or None
        # (the desired attitude is sent as it is, no feed-forward).
        self.attitude_lead_s = attitude_lead_s
        # Attitude setpoints: their body rates sent beside them (ArduCopter), or not.
        self.attitude_body_rates = attitude_body_rates

    @property
    def wants_attitude_rate(self) -> bool:
        """Whether encode needs the desired attitude's rate (`euler_rate_d_rad_s`)."""
        return self.level == "attitude" and (self.attitude_lead_s is not None or self.attitude_body_rates)

    def encode(self, cmd: Command, euler_now_rad=None, euler_rate_d_rad_s=None, reference=None):
        """Returns (message, values sent) or raises NonFiniteSetpoint. `euler_now_rad`: the
        vehicle's attitude (NWU), the tilt an autopilot's angle boost sees under rate setpoints.
        `euler_rate_d_rad_s`: the rate of the desired attitude (NWU Euler rates: the law's
        command filter and the reference's yaw rate), led by under attitude setpoints.
        `reference` (controllers.types.Reference): what the position level sends."""
        if self.level == "position":
            return self._position(reference)
        T = cmd.thrust_n / self.thrust.thrust_max_n
        _check((cmd.thrust_n, T), self.level + " thrust")
        if self.cancel_angle_boost:
            e = cmd.att_d_euler_rad if self.level == "attitude" or euler_now_rad is None else euler_now_rad
            T *= max(0.1, math.cos(e[0]) * math.cos(e[1]))
        T = 0.0 if T < 0.0 else 1.0 if T > 1.0 else T
        ts = self.target
        if self.level == "rates":
            _check(cmd.rate_d_b_rad_s, "rates")
            p, q, r = self._limited(frames.flu_to_frd(cmd.rate_d_b_rad_s))
            msg = mavlink2.MAVLink_set_attitude_target_message(
                self._ms(), ts.sysid, ts.compid, TYPEMASK_IGNORE_ATTITUDE, [1.0, 0.0, 0.0, 0.0],
                p, q, r, T)
            return msg, (p, q, r, 0.0, T)
        if self.level == "attitude":
            _check(cmd.att_d_euler_rad, "attitude")
            q = frames.euler_to_quat(cmd.att_d_euler_rad)
            mask, rates_frd = TYPEMASK_IGNORE_RATES, (0.0, 0.0, 0.0)
            if euler_rate_d_rad_s is not None and self.wants_attitude_rate:
                _check(euler_rate_d_rad_s, "attitude rate")
                if self.attitude_body_rates:
                    w = frames.euler_rates_to_body_rates(cmd.att_d_euler_rad, euler_rate_d_rad_s)
                    mask, rates_frd = TYPEMASK_ATTITUDE_AND_RATES, self._limited(frames.flu_to_frd(w))
                else:
                    q = lead_attitude(q, cmd.att_d_euler_rad, euler_rate_d_rad_s, self.attitude_lead_s)
                    mask, rates_frd = TYPEMASK_IGNORE_ROLL_PITCH_RATES, (0.0, 0.0, -euler_rate_d_rad_s[2])
            quat = frames.quat_nwu_to_ned(q)
            _check((*quat, *rates_frd), "attitude")
            msg = mavlink2.MAVLink_set_attitude_target_message(
                self._ms(), ts.sysid, ts.compid, mask, list(quat), *rates_frd, T)
            return msg, (*quat, T)
        _check(cmd.moment_b_nm, "torque")
        mx, my, mz = frames.flu_to_frd(cmd.moment_b_nm)
        s = self.torque
        c = (_clip1(mx / s.roll_nm), _clip1(my / s.pitch_nm), _clip1(mz / s.yaw_nm))
        _check((mx, my, mz, *c), "torque")
        msg = mavlink2.MAVLink_set_actuator_control_target_message(
            self._ms() * 1000, 0, ts.sysid, ts.compid, [c[0], c[1], c[2], T, 0.0, 0.0, 0.0, 0.0])
        return msg, (c[0], c[1], c[2], 0.0, T)

    def _position(self, ref):
        if ref is None:
            raise ValueError("position setpoints need the reference (encode(..., reference=ref))")
        p, v, a = (frames.nwu_to_ned(x) for x in (ref.pos_w_m, ref.vel_w_m_s, ref.acc_w_m_s2))
        yaw = frames.wrap_pi(-ref.yaw_rad)
        _check((*p, *v, *a, yaw), "position")
        ts = self.target
        msg = mavlink2.MAVLink_set_position_target_local_ned_message(
            self._ms(), ts.sysid, ts.compid, mavlink2.MAV_FRAME_LOCAL_NED, TYPEMASK_PVA_YAW,
            *p, *v, *a, yaw, 0.0)
        return msg, (*p, yaw, math.nan)

    def neutral(self, yaw_nwu_rad: float = 0.0):
        """Level, zero rates and moments, hover thrust: what is streamed before offboard
        (position level: zero velocity, the vehicle hovers where it is)."""
        T = self.thrust.hover_thrust
        ts = self.target
        if self.level == "position":
            return mavlink2.MAVLink_set_position_target_local_ned_message(
                self._ms(), ts.sysid, ts.compid, mavlink2.MAV_FRAME_LOCAL_NED, TYPEMASK_VELOCITY_YAW,
                0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, frames.wrap_pi(-yaw_nwu_rad), 0.0)
        if self.level == "rates":
            return mavlink2.MAVLink_set_attitude_target_message(
                self._ms(), ts.sysid, ts.compid, TYPEMASK_IGNORE_ATTITUDE, [1.0, 0.0, 0.0, 0.0],
                0.0, 0.0, 0.0, T)
        if self.level == "attitude":
            quat = frames.euler_to_quat(frames.euler_nwu_to_ned((0.0, 0.0, yaw_nwu_rad)))
            return mavlink2.MAVLink_set_attitude_target_message(
                self._ms(), ts.sysid, ts.compid, TYPEMASK_IGNORE_RATES, list(quat), 0.0, 0.0, 0.0, T)
        return mavlink2.MAVLink_set_actuator_control_target_message(
            self._ms() * 1000, 0, ts.sysid, ts.compid, [0.0, 0.0, 0.0, T, 0.0, 0.0, 0.0, 0.0])

    def _limited(self, rates_frd):
        """FRD body rates within the autopilot's limit (counted: rate_saturations)."""
        lim = self.rate_limit_rad_s
        if all(abs(v) <= lim for v in rates_frd):
            return tuple(rates_frd)
        self.rate_saturations += 1
        return tuple(max(-lim, min(lim, v)) for v in rates_frd)

    def _ms(self) -> int:
        return int(self._clock_ms()) & 0xFFFFFFFF


def desired_euler_rates(controller, reference) -> tuple[float, float, float]:
    """The rate of the attitude a controller last asked for (NWU Euler rates [rad/s]): its
    command filter's roll and pitch rates (what att_d_euler_rad's roll and pitch come out of)
    and the reference's yaw rate (its psi_d)."""
    dphi, dth = controller.status.filter_rate_rad_s
    return (dphi, dth, reference.yaw_rate_rad_s)


def lead_attitude(q_d, euler_d, euler_rate_d, lead_s):
    """q_d (FLU->NWU) turned on by its own roll/pitch body rate over K: a P attitude loop
    rate_sp = K 2 imag(q_e) (PX4 AttitudeControl) about this target gives the desired rate
    plus K times the error to q_d. The turn q_lead = (sqrt(1 - |v|^2 / 4), v / 2), v = w / K,
    is about body x and y, so PX4's reduced attitude (tilt first) keeps it whole, and on q_d
    its P gives w exactly. w is W(eta_d) eta_dot_d less its yaw-rate part, which the
    autopilot's yaw feed-forward (about world z) adds itself, and less the small body-z part
    of the pitch rate (-sin(phi) theta_dot: PX4 weighs yaw errors down, MC_YAW_WEIGHT)."""
    phi = euler_d[0]
    bx = 0.5 * euler_rate_d[0] * lead_s[0]
    by = 0.5 * math.cos(phi) * euler_rate_d[1] * lead_s[1]
    n2 = bx * bx + by * by
    if n2 > 0.25:  # a turn beyond 60 deg (rates far past any limit): capped there
        f = 0.5 / math.sqrt(n2)
        bx, by, n2 = bx * f, by * f, 0.25
    bw = math.sqrt(1.0 - n2)
    aw, ax, ay, az = q_d
    return (aw * bw - ax * bx - ay * by, aw * bx + ax * bw - az * by,
            aw * by + ay * bw + az * bx, az * bw + ax * by - ay * bx)


def _clip1(v: float) -> float:
    return -1.0 if v < -1.0 else 1.0 if v > 1.0 else v


@dataclass(frozen=True)
class LoopSetup:
    """What the loop needs from the autopilot's parameters before it streams anything."""

    encoder: SetpointEncoder
    thrust: ThrustScale
    loss_s: float  # offboard-loss timeout: telemetry older than this is a lost link
    clock_msg: object  # what keeps a lockstep vehicle's clock running (None: the neutral setpoint)
    stale_s: float  # telemetry older than this: repeat the last safe setpoint


def bundled_vehicle(mission) -> bool:
    """The bundled vehicle serves QL_* parameters; PX4 and ArduPilot serve none."""
    return any(mission.param(n) is not None for n in ("QL_MASS_KG", "QL_SP_RATE_MAX", "QL_LOCKSTEP_HZ"))


def setup_loop(mission, cfg, say, clock_ms) -> LoopSetup:
    """Once the parameters are in: thrust and torque scales, the loss timeout, the rate limit.
    `cfg` is the flight's FlyConfig, `say(text, level)` its notices."""
    ms = mission
    pr = ms.profile
    hover = ms.params[pr.hover_thrust_param]
    loss = ms.params[pr.offboard_loss_param]
    m = cfg.model
    if not (0.05 <= hover.value <= 0.95):
        say(f"{pr.hover_thrust_param} = {hover.value:g} is not a plausible hover thrust: "
            f"using {ms.cfg.hover_thrust_fallback:.4f} from config", "warn")
        hover = type(hover)(ms.cfg.hover_thrust_fallback, "config")
    # (position setpoints: the autopilot's own controller flies, no model or profile is used)
    if (cfg.profile_autopilot is None and not cfg.read_rate_limits and cfg.mission.setpoint != "position"
            and not bundled_vehicle(ms)):
        told = ("the paper's vehicle model" if replace(m, rotor_limits=True) == ModelParams()
                else "the vehicle model given")
        say(f"no vehicle profile: flying {told} ({m.mass_kg:g} kg, its drag, an ideal rate loop) "
            f"on this {pr.name}; `quadlink identify --connect URL --out FILE.toml` learns this "
            f"vehicle in one short flight, then `quadlink fly --profile FILE.toml`", "warn")
    comp = cfg.compensation
    if comp.hover_thrust > 0:  # identified (fly --profile): believed over the parameter
        hover = type(hover)(comp.hover_thrust, "profile")
    thrust = ThrustScale(m.mass_kg * m.g_m_s2 / hover.value, hover.value)
    loss_s = loss.value if loss.value > 0 else cfg.mission.offboard_loss_s
    say(f"hover thrust {hover.value:.4f} ({pr.hover_thrust_param}, from {hover.source}) "
        f"-> F_max {thrust.thrust_max_n:.3f} N; offboard-loss timeout "
        f"{loss_s:g} s ({pr.offboard_loss_param}, from {loss.source})")
    torque = None
    if cfg.mission.setpoint == "torque":
        names = ("QL_KP", "QL_CD", "QL_ARM_M", "QL_ROT_MAX")
        vals = [ms.param(n) for n in names]
        if all(v is not None and v > 0 for v in vals):
            torque = TorqueScale.from_rotor(*vals)
            src = "the vehicle's QL_KP, QL_CD, QL_ARM_M, QL_ROT_MAX"
        else:
            torque = TorqueScale.from_rotor(m.kp_n_s2, m.cd_nm_s2, m.arm_m, m.rotor_speed_max_rad_s)
            src = "the controller's model (the vehicle does not serve QL_*: is it the bundled vehicle?)"
            say("torque setpoints: the autopilot does not serve QL_KP/QL_CD/QL_ARM_M/QL_ROT_MAX; "
                "only the bundled vehicle takes SET_ACTUATOR_CONTROL_TARGET torques", "warn")
        say(f"torque normalisation from {src}: ({torque.roll_nm:.4g}, {torque.pitch_nm:.4g}, "
            f"{torque.yaw_nm:.4g}) N m")
    params = {k: v.value for k, v in ms.params.items() if v.source == "autopilot"}
    boost = cfg.mission.setpoint != "torque" and pr.thrust_angle_boost(params)
    if boost:
        served = ms.param("ATC_ANGLE_BOOST") is not None
        say(f"ATC_ANGLE_BOOST = {'1' if served else 'not served (ArduCopter default 1)'}: "
            f"{pr.name} divides the thrust by cos(tilt); the companion multiplies it by "
            f"cos(tilt) so that the collective is the controller's")
    body_rates = cfg.mission.setpoint == "attitude" and pr.attitude_rates == "body"
    lead = attitude_lead(ms, say) if cfg.mission.setpoint == "attitude" and not body_rates else None
    if body_rates:
        say(f"attitude setpoints carry the desired attitude's body rates (FRD, type_mask 0): {pr.name} "
            f"feeds them forward in its attitude loop")
    encoder = SetpointEncoder(cfg.mission.setpoint, ms.vehicle, thrust, torque, clock_ms=clock_ms,
                              cancel_angle_boost=boost, attitude_lead_s=lead,
                              attitude_body_rates=body_rates)
    lim = ms.param("QL_SP_RATE_MAX")
    lim_src = "QL_SP_RATE_MAX"
    if comp.rate_limit_rad_s > 0:
        lim, lim_src = comp.rate_limit_rad_s, "the profile"
    elif lim is None or not lim > 0:
        lim = comp.rate_limit_fallback_rad_s
        lim_src = (f"config default {math.degrees(lim):.0f} deg/s; {pr.name}'s own "
                   f"{', '.join(pr.rate_limit_params)} not read")
    encoder.rate_limit_rad_s = lim
    if cfg.mission.setpoint == "rates" or body_rates:
        say(f"body-rate setpoints limited to +-{lim:g} rad/s ({lim_src})")
    # What keeps a lockstep vehicle's clock running while no setpoint may reach the
    # autopilot (ArduPilot: one would end GUIDED's takeoff); PX4: the neutral setpoint.
    clock_msg = pr.clock_setpoint(ms.vehicle)
    stale_s = max(cfg.mission.stale_periods / cfg.mission.rate_hz, 0.025)
    return LoopSetup(encoder, thrust, loss_s, clock_msg, stale_s)


def attitude_lead(mission, say) -> tuple[float, float] | None:
    """1/K of the autopilot's roll and pitch attitude P (SetpointEncoder.attitude_lead_s), from
    its parameters or its documented default; None for a profile that names no such gains."""
    pr = mission.profile
    names = pr.attitude_gain_params
    if not names:
        return None
    gains, srcs = [], []
    for name in names:
        k = mission.param(name)
        ok = k is not None and math.isfinite(k) and k > 0
        gains.append(k if ok else pr.attitude_gain_default)
        srcs.append(f"{name} {gains[-1]:g}" + ("" if ok else f" ({pr.name}'s default: not served)"))
    say(f"attitude setpoints led by their rate over the autopilot's attitude gain ({', '.join(srcs)}): "
        f"{pr.name} drops an attitude setpoint's roll and pitch rates, so its P loop gets the "
        f"feed-forward through the attitude")
    return (1.0 / gains[0], 1.0 / gains[1])
