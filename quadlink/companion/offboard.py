"""The offboard loop: a fixed-rate, drift-free scheduler that turns telemetry into setpoints.

Each tick:
  1. the newest ATTITUDE (FRD body rates) and LOCAL_POSITION_NED become a `State` in NWU with
     Euler-angle rates (`state_from_telemetry`, through quadlink.base.frames only);
     in real time that state is predicted forward to when the setpoint will act (telemetry
     age from time_boot_ms, the setpoint's trip from TIMESYNC: quadlink.companion.predict); the log
     keeps the measured state;
  2. the controller runs on it against the anchored reference;
  3. its command becomes one setpoint message (`SetpointEncoder`): every float is checked and
     a non-finite one never leaves the process (the last safe setpoint is sent instead).
     Body rates are limited to the autopilot's QL_SP_RATE_MAX (counted: rate_saturations).

Setpoint levels (ARCHITECTURE.md "Conventions on the wire"):
  rates     SET_ATTITUDE_TARGET, type_mask 128 (ignore attitude): FRD body rates from the
            attitude layer's virtual rate, normalized thrust T = F / F_max,
            F_max = m g / hover thrust (PX4 MPC_THR_HOVER, ArduPilot MOT_THST_HOVER; ArduPilot
            only once GUID_OPTIONS bit 3 makes thrust thrust, and times cos(tilt) when
            ATC_ANGLE_BOOST would divide it by that).
  attitude  SET_ATTITUDE_TARGET, type_mask 7 (ignore body rates): the FRD->NED quaternion of the
            desired attitude and the same T.
  torque    SET_ACTUATOR_CONTROL_TARGET group 0: controls[0..2] = FRD moments divided by
            (kp l w_max^2, kp l w_max^2, 2 cd w_max^2), controls[3] = T: the paper's full
            attitude laws in the companion. The bundled vehicle as PX4 only (PX4 ignores
            group-0 actuator controls in offboard since v1.13; ArduPilot has no such input).

Clocks. Real time: the companion's clock is time.monotonic; ticks sit on absolute deadlines
t0 + k T (sleep to shortly before, then spin: SpinTuner, PERF_NOTES.md), a late tick does not shift later
ones, and missed deadlines are skipped, not bunched. Lockstep (the vehicle serves QL_LOCKSTEP=1):
each setpoint advances the vehicle's physics by exactly 1/rate, so the companion's clock is the
vehicle's simulated time (a step count) and it waits for the telemetry after each setpoint
instead of sleeping. Link loss is always judged on the wall clock.

Telemetry older than `stale_s` (a few periods) makes the loop repeat the last safe setpoint
instead of running the controller on old data; older than the autopilot's offboard-loss
timeout (COM_OF_LOSS_T) it is a lost link: the mission stops streaming, asks for hold and
land, and the flight ends with Outcome.LINK_LOST.
"""
from __future__ import annotations

import gc
import math
import signal
import sys
import threading
import time
from collections import deque
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink2

from controllers.params import ModelParams
from controllers.types import Command, NonFiniteInput, Reference, State

from quadlink.base import frames
from quadlink.companion.flightlog import (CSV_NAME, EVENTS_NAME, METRICS_NAME, TLOG_NAME, FlightCsv, TlogWriter,
                        write_json)
from quadlink.mavlink.link import DEFAULT_URL, Link, companion_heartbeat, connect
from quadlink.companion.mission import (Finished, Mission, MissionConfig, Notice, Outcome, Send, SetpointMode,
                      StartTrajectory, StopTrajectory, Target, command_long, profile_for)
from quadlink.companion.predict import ClockOffset, PredictConfig, RoundTrip, predict_state
from quadlink.base.stats import Distribution, Intervals
from quadlink.base.trajectories import anchored

SETPOINT_LEVELS = ("rates", "attitude", "torque")
LOCKSTEP_UNUSED_STREAMS = ("ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT", "GPS_RAW_INT", "ALTITUDE",
                           "ATTITUDE_TARGET", "VFR_HUD")
RATE_MIN_HZ, RATE_MAX_HZ = 10.0, 500.0
NAN6 = (math.nan,) * 6
TYPEMASK_IGNORE_RATES = 0b0000_0111  # ATTITUDE_TARGET_TYPEMASK_BODY_{ROLL,PITCH,YAW}_RATE_IGNORE
TYPEMASK_IGNORE_ATTITUDE = 0b1000_0000  # ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE


class NonFiniteSetpoint(ValueError):
    """A setpoint with NaN or infinity was about to be sent (it was not)."""


# --------------------------------------------------------------------------- state


class StateBuilder:
    """ATTITUDE + LOCAL_POSITION_NED -> controllers.types.State (NWU, Euler-angle rates).

    Yaw is unwrapped so it stays continuous across +-pi, as an integrated yaw is in the
    offline simulation."""

    def __init__(self):
        self._psi = None

    def reset(self) -> None:
        self._psi = None

    def build(self, att, pos) -> State:
        euler = frames.euler_ned_to_nwu((att.roll, att.pitch, att.yaw))
        rate_flu = frames.frd_to_flu((att.rollspeed, att.pitchspeed, att.yawspeed))
        euler_rate = frames.body_rates_to_euler_rates(euler, rate_flu)
        psi = euler[2]
        if self._psi is not None:
            psi = self._psi + frames.wrap_pi(psi - self._psi)
        self._psi = psi
        return State(frames.ned_to_nwu((pos.x, pos.y, pos.z)),
                     frames.ned_to_nwu((pos.vx, pos.vy, pos.vz)),
                     (euler[0], euler[1], psi), euler_rate)


def state_from_telemetry(att, pos) -> State:
    return StateBuilder().build(att, pos)


# --------------------------------------------------------------------------- setpoints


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
                 torque: TorqueScale | None = None, clock_ms=None, cancel_angle_boost: bool = False):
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

    def encode(self, cmd: Command, euler_now_rad=None):
        """Returns (message, values sent) or raises NonFiniteSetpoint. `euler_now_rad`: the
        vehicle's attitude (NWU), the tilt an autopilot's angle boost sees under rate setpoints."""
        T = cmd.thrust_n / self.thrust.thrust_max_n
        _check((cmd.thrust_n, T), self.level + " thrust")
        if self.cancel_angle_boost:
            e = cmd.att_d_euler_rad if self.level == "attitude" or euler_now_rad is None else euler_now_rad
            T *= max(0.1, math.cos(e[0]) * math.cos(e[1]))
        T = 0.0 if T < 0.0 else 1.0 if T > 1.0 else T
        ts = self.target
        if self.level == "rates":
            _check(cmd.rate_d_b_rad_s, "rates")
            p, q, r = frames.flu_to_frd(cmd.rate_d_b_rad_s)
            lim = self.rate_limit_rad_s
            if abs(p) > lim or abs(q) > lim or abs(r) > lim:
                self.rate_saturations += 1
                p, q, r = (max(-lim, min(lim, v)) for v in (p, q, r))
            msg = mavlink2.MAVLink_set_attitude_target_message(
                self._ms(), ts.sysid, ts.compid, TYPEMASK_IGNORE_ATTITUDE, [1.0, 0.0, 0.0, 0.0],
                p, q, r, T)
            return msg, (p, q, r, 0.0, T)
        if self.level == "attitude":
            _check(cmd.att_d_euler_rad, "attitude")
            quat = frames.euler_to_quat(frames.euler_nwu_to_ned(cmd.att_d_euler_rad))
            _check(quat, "attitude")
            msg = mavlink2.MAVLink_set_attitude_target_message(
                self._ms(), ts.sysid, ts.compid, TYPEMASK_IGNORE_RATES, list(quat),
                0.0, 0.0, 0.0, T)
            return msg, (*quat, T)
        _check(cmd.moment_b_nm, "torque")
        mx, my, mz = frames.flu_to_frd(cmd.moment_b_nm)
        s = self.torque
        c = (_clip1(mx / s.roll_nm), _clip1(my / s.pitch_nm), _clip1(mz / s.yaw_nm))
        _check((mx, my, mz, *c), "torque")
        msg = mavlink2.MAVLink_set_actuator_control_target_message(
            self._ms() * 1000, 0, ts.sysid, ts.compid, [c[0], c[1], c[2], T, 0.0, 0.0, 0.0, 0.0])
        return msg, (c[0], c[1], c[2], 0.0, T)

    def neutral(self, yaw_nwu_rad: float = 0.0):
        """Level, zero rates and moments, hover thrust: what is streamed before offboard."""
        T = self.thrust.hover_thrust
        ts = self.target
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

    def _ms(self) -> int:
        return int(self._clock_ms()) & 0xFFFFFFFF


def _clip1(v: float) -> float:
    return -1.0 if v < -1.0 else 1.0 if v > 1.0 else v


# --------------------------------------------------------------------------- reference


class ReferenceClock:
    """The anchored trajectory in trajectory time tau = now - t0; after `freeze(now)` it holds
    the point reached then, with zero derivatives (a hold setpoint for the controller)."""

    def __init__(self, trajectory, t0_s: float, origin_w_m, yaw0_rad: float):
        self.traj = anchored(trajectory, origin_w_m, yaw0_rad)
        self.t0 = t0_s
        self._frozen: Reference | None = None
        self.frozen_tau = None

    def tau(self, now: float) -> float:
        return now - self.t0

    def freeze(self, now: float) -> None:
        if self._frozen is None:
            tau = self.tau(now)
            r = self.traj.sample(tau)
            self._frozen = Reference(r.pos_w_m, yaw_rad=r.yaw_rad)
            self.frozen_tau = tau

    def sample(self, now: float) -> Reference:
        if self._frozen is not None:
            return self._frozen
        return self.traj.sample(self.tau(now))


# --------------------------------------------------------------------------- scheduler


class LoopTiming:
    """A loop's timing in constant memory (quadlink.base.stats): tick rate and jitter, lateness
    distribution, and the last RECENT lateness values for the live status line."""

    RECENT = 256

    def __init__(self):
        self.intervals = Intervals()
        self.late = Distribution()
        self.recent = deque(maxlen=self.RECENT)

    def add(self, now: float, late: float) -> None:
        self.intervals.add(now)
        self.late.add(late)
        self.recent.append(late)

    def __len__(self) -> int:
        return self.intervals.n

    def stats(self, period_s: float, misses: int) -> dict:
        n, iv, la = self.intervals.n, self.intervals, self.late
        jitter = iv.jitter_s
        out = {"ticks": n, "period_ms": 1e3 * period_s, "deadline_misses": misses,
               "achieved_hz": iv.rate_hz, "lateness_p50_ms": None, "lateness_p99_ms": None,
               "lateness_max_ms": None, "jitter_ms": None if jitter is None else 1e3 * jitter}
        if n:
            out["lateness_p50_ms"] = 1e3 * la.quantile(0.5)
            out["lateness_p99_ms"] = 1e3 * la.quantile(0.99)
            out["lateness_max_ms"] = 1e3 * la.max
        return out


class Scheduler:
    """Absolute deadlines t0 + k T (drift-free). Pure: the caller passes the time.

    `deadline` is the next tick's due time. `tick(now)` records a tick that ran at `now` and
    moves on to the first deadline still in the future, counting the ones skipped as misses,
    so a stall is followed by one tick, not a burst."""

    def __init__(self, period_s: float, t0_s: float):
        if not (period_s > 0.0 and math.isfinite(period_s)):
            raise ValueError(f"scheduler period must be positive, not {period_s!r}")
        self.period = period_s
        self.t0 = t0_s
        self.k = 0
        self.ticks = 0
        self.misses = 0
        self.timing = LoopTiming()

    @property
    def deadline(self) -> float:
        return self.t0 + self.k * self.period

    def tick(self, now: float) -> float:
        late = now - self.deadline
        self.timing.add(now, late)
        self.ticks += 1
        k_next = self.k + 1
        # The first deadline strictly after now; every one jumped over was missed.
        behind = int(math.floor((now - self.t0) / self.period)) + 1
        if behind > k_next:
            self.misses += behind - k_next
            k_next = behind
        self.k = k_next
        return late

    def stats(self) -> dict:
        return self.timing.stats(self.period, self.misses)


class SpinTuner:
    """How long before a deadline to stop sleeping and spin: the wake-up overshoot of this
    machine's timed waits, learnt from the loop's own waits. Spinning costs CPU for every
    microsecond of it (a fixed 0.3 ms was 7.5 % of a core at 250 Hz); too short a spin makes
    ticks late by the overshoot (~70 us here with Linux's default 50 us timer slack, ~10-50 us
    with 1 us). spin_s = the 99th percentile of the last WINDOW overshoots + MARGIN_S, within
    [MIN_S, MAX_S]; INITIAL_S until WINDOW // 4 waits have been seen."""

    INITIAL_S = 3e-4
    MIN_S = 2e-5
    MAX_S = 1e-3
    MARGIN_S = 2e-5
    WINDOW = 256

    def __init__(self):
        self.spin_s = self.INITIAL_S
        self._over = deque(maxlen=self.WINDOW)
        self._since = 0

    def add(self, overshoot_s: float) -> None:
        self._over.append(overshoot_s)
        self._since += 1
        if self._since >= 32 and len(self._over) >= self.WINDOW // 4:
            self._since = 0
            s = sorted(self._over)
            spin = s[int(0.99 * (len(s) - 1))] + self.MARGIN_S
            self.spin_s = min(self.MAX_S, max(self.MIN_S, spin))


@contextmanager
def fine_timer_slack(slack_ns: int = 1000):
    """Linux lets a timed wait end up to the thread's timer slack (default 50 us) late, to
    batch wake-ups; a real-time loop wants its wake-ups on time (measured: select's overshoot
    p50 ~70 us -> ~10-50 us with 1 us), so the loop's thread asks for `slack_ns` and gives the
    old value back after. Elsewhere (no prctl) it does nothing."""
    prctl = _prctl()
    old = None
    if prctl is not None:
        old = prctl(30, 0, 0, 0, 0)  # PR_GET_TIMERSLACK
        if old < 0 or prctl(29, slack_ns, 0, 0, 0) != 0:  # PR_SET_TIMERSLACK
            old = None
    try:
        yield
    finally:
        if old is not None:
            prctl(29, old, 0, 0, 0)


def _prctl():
    if not sys.platform.startswith("linux"):
        return None
    try:
        import ctypes
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None


def wait_until(deadline: float, clock, wait, on_wake=None, spin_s: float = 3e-4, tuner: SpinTuner | None = None) -> None:
    """Block until `deadline` on `clock`: `wait(timeout)` (a select on the link, which returns
    early, true, when data arrives; `on_wake()` then handles it) until `spin_s` (or the
    tuner's figure) before the deadline, then spin, still handling arrivals (PERF_NOTES.md:
    sleep-then-spin halves p99 lateness). A wait that timed out tells the tuner how late it
    woke."""
    while True:
        now = clock()
        rem = deadline - now
        if rem <= 0.0:
            return
        spin = tuner.spin_s if tuner is not None else spin_s
        if rem > spin:
            woke = wait(rem - spin)
            if tuner is not None and not woke:
                tuner.add(clock() - (deadline - spin))
        if on_wake is not None:
            on_wake()


# --------------------------------------------------------------------------- the flight


@dataclass
class FlyConfig:
    """Everything `quadlink fly` needs; tests build one directly."""

    trajectory: object
    trajectory_name: str
    model: ModelParams
    url: str = DEFAULT_URL
    controller: str = "absmc-ext"
    scenario: object | None = None  # quadlink.offline.scenarios.Scenario, for metrics and the truth
    setpoint: str = "rates"
    rate_hz: float = 100.0
    duration_s: float = 30.0
    steady_from_s: float = 10.0
    takeoff_alt_m: float = 1.0
    hold_s: float = 2.0
    log_dir: Path | None = None
    connect_timeout_s: float = 5.0
    signing_key: bytes | None = None
    switch: str | None = None
    gains_path: Path | None = None
    use_lockstep: bool = True
    allow_param_write: bool = False  # ArduPilot: set GUID_OPTIONS bit 3 (read back) instead of stopping
    controller_obj: object | None = None  # a ready controller (tests' stand-ins)
    hover_thrust_fallback: float | None = None  # None: m g / F_max of the model
    offboard_loss_fallback_s: float = 1.0
    stale_periods: float = 4.0
    # Latency compensation (quadlink.companion.predict; docs/companion.md): real time only.
    predict: PredictConfig = field(default_factory=PredictConfig)
    # Body-rate setpoint limit when the autopilot serves none (PX4 MC_ROLLRATE_MAX 220 deg/s)
    rate_limit_fallback_rad_s: float = math.radians(220.0)
    status: object | None = None  # callable(dict) ~4 times a second of wall time
    notice: object | None = None  # callable(text, level)
    handle_signals: bool = True
    mission_overrides: dict = field(default_factory=dict)
    # Divergence guard: a tracking error above this in offboard aborts to hold and land (exit 7).
    # The default is metrics.DIVERGED_ERROR_M, where a flight counts as diverged; inf: off.
    max_error_m: float = 5.0

    def __post_init__(self):
        if not (self.max_error_m > 0):
            raise ValueError(f"--max-error must be a positive number of metres, not {self.max_error_m!r}")
        if self.setpoint not in SETPOINT_LEVELS:
            raise ValueError(f"unknown setpoint level {self.setpoint!r}; valid: {', '.join(SETPOINT_LEVELS)}")
        if not (RATE_MIN_HZ <= self.rate_hz <= RATE_MAX_HZ):
            raise ValueError(f"--rate must be in [{RATE_MIN_HZ:g}, {RATE_MAX_HZ:g}] Hz, not {self.rate_hz:g}")
        if not (self.duration_s > 0 and math.isfinite(self.duration_s)):
            raise ValueError(f"--duration must be a positive number of seconds, not {self.duration_s!r}")
        if not (0.3 <= self.takeoff_alt_m <= 50.0):
            raise ValueError(f"--takeoff-alt must be in [0.3, 50] m, not {self.takeoff_alt_m!r}")
        if not (0.0 <= self.hold_s < math.inf):
            raise ValueError(f"--hold must be a finite number of seconds >= 0, not {self.hold_s!r}")
        if not (0.0 < self.connect_timeout_s < math.inf):
            raise ValueError(f"--connect-timeout must be a finite number of seconds > 0, "
                             f"not {self.connect_timeout_s!r}")


@dataclass
class FlightResult:
    outcome: Outcome
    reason: str
    metrics: dict | None
    log: dict | None
    log_dir: Path | None
    lockstep: bool
    loop: dict
    events: list

    @property
    def exit_code(self) -> int:
        return self.outcome.exit_code


class Interrupts:
    """SIGINT / SIGTERM become a counter the loop reads: no KeyboardInterrupt in the middle of a
    socket call or a half-written log row."""

    def __init__(self, enabled: bool):
        self.count = 0
        self.seen = 0
        self.names: list[str] = []
        self._old = {}
        self.enabled = enabled and threading.current_thread() is threading.main_thread()

    def __enter__(self):
        if self.enabled:
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handler)
        return self

    def _handler(self, signum, frame):
        self.count += 1
        self.names.append("Ctrl-C" if signum == signal.SIGINT else "SIGTERM")

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)
        return False

    def poll(self):
        """Names of the interrupts that arrived since the last poll."""
        new = self.names[self.seen:self.count]
        self.seen = self.count
        return new


class Flight:
    """One `quadlink fly` run: link, mission, controller, log. `run()` returns a FlightResult."""

    def __init__(self, cfg: FlyConfig):
        self.cfg = cfg
        self.events: list[tuple[float, str, str]] = []
        self._wall0 = time.perf_counter()
        self._mono0 = time.monotonic()
        self._lock_steps = 0
        self._lock_base = None
        self.lockstep = False
        self.ref: ReferenceClock | None = None
        self.state_builder = StateBuilder()
        self.encoder: SetpointEncoder | None = None
        self._clock_msg = None
        self.last_safe = None  # (message, values)
        self.last_cmd: Command | None = None
        self.last_state: State | None = None
        self.last_update_t = None
        self.nonfinite_run = 0
        self.nonfinite_total = 0
        self._diverged = False  # the divergence guard fired (once)
        self.stale_ticks = 0
        self.lockstep_resends = 0
        self.csv = FlightCsv(cfg.log_dir / CSV_NAME if cfg.log_dir else None)
        self.tlog = TlogWriter(cfg.log_dir / TLOG_NAME) if cfg.log_dir else None
        self._last_status_wall = 0.0
        self._next_hb = -math.inf
        self.finished: Finished | None = None
        self.ctrl = None
        self.link: Link | None = None
        self.mission: Mission | None = None
        self.telemetry_wall = None  # wall time of the newest ATTITUDE or LOCAL_POSITION_NED
        self.clock_offset = ClockOffset(cfg.predict.window_s)
        self.round_trip = RoundTrip(cfg.predict.rtt_window_s)
        self._next_timesync = -math.inf
        self.out_of_order = 0  # telemetry older (time_boot_ms) than the one held: not used
        self.horizons = Distribution()  # prediction horizons used [s]

    # -------------------------------------------------------------- clocks

    def now(self) -> float:
        """The companion's clock: monotonic, or simulated time while in lockstep."""
        if self.lockstep:
            return self._lock_base + self._lock_steps / self.cfg.rate_hz
        return time.monotonic() - self._mono0

    def _ms(self) -> int:
        return int(1000.0 * self.now())

    # -------------------------------------------------------------- output

    def say(self, text: str, level: str = "info") -> None:
        self.events.append((self.now(), level, text))
        if self.cfg.notice is not None:
            self.cfg.notice(text, level)

    # -------------------------------------------------------------- setup

    def _make_controller(self):
        if self.cfg.controller_obj is not None:
            return self.cfg.controller_obj
        from quadlink.base.gains import build_controller
        return build_controller(self.cfg.controller, self.cfg.model, switch=self.cfg.switch,
                                path=self.cfg.gains_path)

    def run(self) -> FlightResult:
        cfg = self.cfg
        self.ctrl = self._make_controller()  # config errors before anything is connected
        with Interrupts(cfg.handle_signals) as intr:
            self.intr = intr
            try:
                self._connect()
                self._fly()
            except Exception as e:
                # A bug must not leave the vehicle in offboard with nobody streaming: ask for
                # hold and land (the offboard-loss failsafe would follow anyway), then re-raise.
                if self.mission is not None and self.link is not None and not self.mission.done:
                    v = self.mission.vehicle
                    for _ in range(2):
                        self.link.send(self.mission.profile.set_hold(v))
                        self.link.send(self.mission.profile.land(v))
                    self.say(f"internal error ({type(e).__name__}: {e}): asked the autopilot "
                             f"for hold and land", "error")
                raise
            finally:
                if self.link is not None:
                    self.link.close()
                self.csv.close()
        return self._result()

    def _connect(self) -> None:
        cfg = self.cfg
        self.say(f"connecting to {cfg.url} (timeout {cfg.connect_timeout_s:g} s)")
        link, ident, early = connect(cfg.url, timeout_s=cfg.connect_timeout_s, tlog=self.tlog,
                                     signing_key=cfg.signing_key)
        self.link = link
        if cfg.signing_key is not None:
            self.say("MAVLink 2 signing: outgoing frames signed, unsigned incoming frames ignored "
                     "(HEARTBEAT and RADIO_STATUS excepted)")
        profile = profile_for(ident.autopilot, ident.vehicle_type)
        self.say(f"autopilot: {ident.autopilot_name} {ident.type_name} (system {ident.sysid}, "
                 f"component {ident.compid}) via {link.endpoint}; profile {profile.name}")
        if cfg.setpoint == "torque" and not profile.torque_setpoints:
            from quadlink.base.config import ConfigError
            raise ConfigError(f"--setpoint torque: {profile.name} has no SET_ACTUATOR_CONTROL_TARGET "
                              f"input; use --setpoint rates or attitude")
        hover_fb = cfg.hover_thrust_fallback
        if hover_fb is None:
            m = cfg.model
            hover_fb = m.mass_kg * m.g_m_s2 / m.thrust_max_n
        mc = MissionConfig(takeoff_alt_m=cfg.takeoff_alt_m, duration_s=cfg.duration_s,
                           hold_s=cfg.hold_s, rate_hz=cfg.rate_hz, want_lockstep=cfg.use_lockstep,
                           wait_for_loop=True, allow_param_write=cfg.allow_param_write,
                           hover_thrust=hover_fb, offboard_loss_s=cfg.offboard_loss_fallback_s,
                           **cfg.mission_overrides)
        self.mission = Mission(profile, mc, Target(ident.sysid, ident.compid))
        now = self.now()
        for m in early:
            self._execute(self.mission.handle(m, now))
        if cfg.signing_key is None and any(_is_signed_frame(m) for m in early):
            self.say("the autopilot signs its messages (MAVLink 2 signing) and will probably ignore "
                     "unsigned commands: give its key with --signing-key FILE", "warn")

    # -------------------------------------------------------------- the loop

    def _on_message(self, msg) -> None:
        kind = msg.get_type()
        if kind in ("ATTITUDE", "LOCAL_POSITION_NED") and msg.get_srcSystem() == self.mission.vehicle.sysid:
            tel = self.mission.tel
            held = tel.attitude if kind == "ATTITUDE" else tel.position
            # A jittery link reorders: an older sample must not replace a newer one (a jump
            # back of more than 1 s is a vehicle reboot and is taken).
            if held is not None and 0 < held.time_boot_ms - msg.time_boot_ms < 1000:
                self.out_of_order += 1
                return
            self.telemetry_wall = time.monotonic()
            self.clock_offset.add(self.now(), msg.time_boot_ms / 1000.0)
        elif kind == "TIMESYNC" and msg.tc1 != 0 and not self.lockstep:
            self.round_trip.add(self.now(), self.now() - msg.ts1 * 1e-9)
        self._execute(self.mission.handle(msg, self.now()))

    def _drain(self) -> None:
        for m in self.link.receive():
            self._on_message(m)

    def _execute(self, actions) -> None:
        for a in actions:
            if isinstance(a, Send):
                self.link.send(a.msg)
            elif isinstance(a, Notice):
                self.say(a.text, a.level)
            elif isinstance(a, StartTrajectory):
                self.ref = ReferenceClock(self.cfg.trajectory, a.t_s, a.origin_w_m, a.yaw0_rad)
                self.ctrl.reset()
                self.state_builder.reset()
                self.last_update_t = None
                o = a.origin_w_m
                self.say(f"offboard: flying {self.cfg.trajectory_name} for {self.cfg.duration_s:g} s "
                         f"from ({o[0]:.2f}, {o[1]:.2f}, {o[2]:.2f}) m NWU, heading "
                         f"{math.degrees(a.yaw0_rad):.0f} deg")
            elif isinstance(a, StopTrajectory):
                if self.ref is not None:
                    self.ref.freeze(a.t_s)
            elif isinstance(a, Finished):
                self.finished = a

    def _setup_encoder(self) -> None:
        """Once the parameters are in: thrust and torque scales, the loss timeout, lockstep."""
        ms, cfg = self.mission, self.cfg
        pr = ms.profile
        hover = ms.params[pr.hover_thrust_param]
        loss = ms.params[pr.offboard_loss_param]
        m = cfg.model
        if not (0.05 <= hover.value <= 0.95):
            self.say(f"{pr.hover_thrust_param} = {hover.value:g} is not a plausible hover thrust: "
                     f"using {ms.cfg.hover_thrust:.4f} from config", "warn")
            hover = type(hover)(ms.cfg.hover_thrust, "config")
        self.thrust = ThrustScale(m.mass_kg * m.g_m_s2 / hover.value, hover.value)
        self.loss_s = loss.value if loss.value > 0 else cfg.offboard_loss_fallback_s
        self.say(f"hover thrust {hover.value:.4f} ({pr.hover_thrust_param}, from {hover.source}) "
                 f"-> F_max {self.thrust.thrust_max_n:.3f} N; offboard-loss timeout "
                 f"{self.loss_s:g} s ({pr.offboard_loss_param}, from {loss.source})")
        torque = None
        if cfg.setpoint == "torque":
            names = ("QL_KP", "QL_CD", "QL_ARM_M", "QL_ROT_MAX")
            vals = [ms.param(n) for n in names]
            if all(v is not None and v > 0 for v in vals):
                torque = TorqueScale.from_rotor(*vals)
                src = "the vehicle's QL_KP, QL_CD, QL_ARM_M, QL_ROT_MAX"
            else:
                torque = TorqueScale.from_rotor(m.kp_n_s2, m.cd_nm_s2, m.arm_m, m.rotor_speed_max_rad_s)
                src = "the controller's model (the vehicle does not serve QL_*: is it the bundled vehicle?)"
                self.say("torque setpoints: the autopilot does not serve QL_KP/QL_CD/QL_ARM_M/QL_ROT_MAX; "
                         "only the bundled vehicle takes SET_ACTUATOR_CONTROL_TARGET torques", "warn")
            self.say(f"torque normalisation from {src}: ({torque.roll_nm:.4g}, {torque.pitch_nm:.4g}, "
                     f"{torque.yaw_nm:.4g}) N m")
        params = {k: v.value for k, v in ms.params.items() if v.source == "autopilot"}
        boost = cfg.setpoint != "torque" and pr.thrust_angle_boost(params)
        if boost:
            served = ms.param("ATC_ANGLE_BOOST") is not None
            self.say(f"ATC_ANGLE_BOOST = {'1' if served else 'not served (ArduCopter default 1)'}: "
                     f"{pr.name} divides the thrust by cos(tilt); the companion multiplies it by "
                     f"cos(tilt) so that the collective is the controller's")
        self.encoder = SetpointEncoder(cfg.setpoint, ms.vehicle, self.thrust, torque, clock_ms=self._ms,
                                       cancel_angle_boost=boost)
        lim = ms.param("QL_SP_RATE_MAX")
        lim_src = "QL_SP_RATE_MAX"
        if lim is None or not lim > 0:
            lim, lim_src = cfg.rate_limit_fallback_rad_s, "config default (PX4 MC_ROLLRATE_MAX)"
        self.encoder.rate_limit_rad_s = lim
        if cfg.setpoint == "rates":
            self.say(f"body-rate setpoints limited to +-{lim:g} rad/s ({lim_src})")
        # What keeps a lockstep vehicle's clock running while no setpoint may reach the
        # autopilot (ArduPilot: one would end GUIDED's takeoff); PX4: the neutral setpoint.
        self._clock_msg = pr.clock_setpoint(ms.vehicle)
        self.stale_s = max(cfg.stale_periods / cfg.rate_hz, 0.025)

    def _fly(self) -> None:
        ms = self.mission
        # Until the parameters are in, the wall clock (a lockstep vehicle paces itself in real
        # time until setpoints come). Then the loop sets itself up (thrust scale, lockstep
        # probe) and the rest of preflight runs in the loop proper, so that a lockstep
        # vehicle is stepped while its checks are made.
        self._execute(ms.tick(self.now()))
        while not ms.done and not ms.params_done:
            self._check_interrupts()
            self._heartbeat()
            self.link.wait(0.01)
            self._drain()
            self._check_link_preflight()
            self._execute(ms.tick(self.now()))
        if ms.done:
            return
        self._set_up_loop()
        if ms.done:
            return
        self._execute(ms.loop_ready(self.now()))
        # Everything allocated so far (modules, the controller, pymavlink's tables) moves to
        # the permanent generation: the collector then scans only what the loop allocates, and
        # its occasional full collections stop costing milliseconds mid-flight (measured: p99
        # lateness at 250 Hz 0.5-3 ms without, 0.01-0.2 ms with).
        gc.collect()
        gc.freeze()
        try:
            if ms.lockstep:
                self._run_lockstep()
            else:
                self._run_realtime()
        finally:
            gc.unfreeze()

    def _set_up_loop(self) -> None:
        ms = self.mission
        self._setup_encoder()
        if ms.lockstep is None:
            ms.lockstep = self._probe_lockstep()
        if ms.lockstep and not ms.lockstep_rate_ok:
            self._execute(ms.fault(self.now(), f"the vehicle runs lockstep but refused QL_LOCKSTEP_HZ="
                                               f"{self.cfg.rate_hz:g} (it needs 1000/N Hz: 50, 100, 200, 250, 500)"))
            return
        if ms.lockstep:
            self.say(f"lockstep: each setpoint advances the vehicle by 1/{self.cfg.rate_hz:g} s; "
                     f"the companion runs on simulated time")
            # A simulated vehicle in lockstep has no other client on this link: switch off the
            # streams the companion does not read (each costs a parse per step).
            for name in LOCKSTEP_UNUSED_STREAMS:
                msg_id = getattr(mavlink2, f"MAVLINK_MSG_ID_{name}")
                self.link.send(command_long(ms.vehicle, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, -1.0))
        else:
            self.say(f"real time: setpoints at {self.cfg.rate_hz:g} Hz on absolute deadlines")

    def _probe_lockstep(self, n: int = 6) -> bool:
        """Does the vehicle step its simulation by one period per setpoint? (It serves
        QL_LOCKSTEP_HZ but not QL_LOCKSTEP.) Send `n` neutral setpoints back to back, each
        after the telemetry of the previous one: a lockstep vehicle answers each at once,
        its clock advancing by exactly n/QL_LOCKSTEP_HZ, and then stays silent; a real-time
        vehicle keeps streaming on its own clock."""
        tel, link = self.mission.tel, self.link
        # A first setpoint takes a lockstep vehicle out of its real-time fallback; whatever
        # it had in flight from a real-time tick arrives meanwhile and is not counted.
        link.send(self._idle_setpoint())
        until = time.monotonic() + 0.03
        while time.monotonic() < until:
            link.wait(until - time.monotonic())
            self._drain()
        stamps = []
        wall0 = None
        for _ in range(n):
            prev = tel.attitude
            link.send(self._idle_setpoint())
            until = time.monotonic() + 0.1
            while not _newer(tel.attitude, prev) and time.monotonic() < until:
                link.wait(until - time.monotonic())
                self._drain()
            if not _newer(tel.attitude, prev):
                self.say("lockstep probe: no telemetry within 0.1 s of a setpoint: real time")
                return False
            stamps.append(tel.attitude.time_boot_ms)
            if wall0 is None:
                wall0 = time.monotonic()
        wall = time.monotonic() - wall0
        steps = [b - a for a, b in zip(stamps, stamps[1:])]
        advance_s = (stamps[-1] - stamps[0]) / 1000.0
        last = tel.attitude
        until = time.monotonic() + 0.06
        while time.monotonic() < until:
            link.wait(until - time.monotonic())
            self._drain()
        silent = tel.attitude is last
        step = advance_s / (n - 1)
        regular = max(steps) - min(steps) <= 2  # stamps are whole milliseconds, truncated
        # Silence is the telling sign: a real-time vehicle streams ATTITUDE at >= 10 Hz whatever
        # we do (and answered each probe only because its stream came round). Wall time is
        # reported but not used: on a loaded machine round trips can take as long as a step.
        lockstep = silent and regular and step > 0.0
        self.say(f"lockstep probe: {n - 1} setpoints advanced the vehicle {1e3 * advance_s:.0f} ms "
                 f"(steps {steps} ms) in {1e3 * wall:.1f} ms of wall time, then it "
                 f"{'stayed silent' if silent else 'kept streaming'}: {'lockstep' if lockstep else 'real time'}")
        if lockstep and abs(step - 1.0 / self.cfg.rate_hz) > 1.5e-3:
            self.mission.lockstep_rate_ok = False
        return lockstep

    def _check_interrupts(self) -> None:
        for name in self.intr.poll():
            self._execute(self.mission.interrupt(self.now(), name))

    def _heartbeat(self) -> None:
        now = self.now()
        if now >= self._next_hb:
            self.link.send(companion_heartbeat())
            self._next_hb = now + 1.0

    def _timesync(self) -> None:
        """A TIMESYNC request now and then: the round trip for latency compensation."""
        hz = self.cfg.predict.timesync_hz
        now = self.now()
        if self.cfg.predict.enabled and hz > 0 and now >= self._next_timesync:
            self.link.send(mavlink2.MAVLink_timesync_message(0, int(now * 1e9)))
            self._next_timesync = now + 1.0 / hz

    def _check_link_preflight(self) -> None:
        hb_t = self.mission.tel.heartbeat_t
        if self.now() - hb_t > 3.0 and hb_t > -math.inf:
            self._execute(self.mission.link_lost(self.now(), "heartbeats stopped during preflight"))

    def _link_age_s(self) -> float:
        """Wall time since the last telemetry; 0 before the first (preflight's own timeout
        names what never came)."""
        if self.telemetry_wall is None:
            return 0.0
        return time.monotonic() - self.telemetry_wall

    def _check_link(self) -> bool:
        age = self._link_age_s()
        if age > self.loss_s:
            self._execute(self.mission.link_lost(
                self.now(), f"link lost: no telemetry from the vehicle for {age:.2f} s "
                            f"(> offboard-loss timeout {self.loss_s:g} s); stopped streaming, asked "
                            f"for hold and land"))
            return False
        return True

    def _run_realtime(self) -> None:
        ms, link = self.mission, self.link
        period = 1.0 / self.cfg.rate_hz
        sched = Scheduler(period, self.now() + period)
        self.sched = sched
        # The bundled vehicle gets neutral setpoints in every phase: if it runs lockstep after
        # all (--no-lockstep), they keep its clock running at our rate, i.e. in real time.
        always = ms.param("QL_LOCKSTEP_HZ") is not None
        self.spin = tuner = SpinTuner()
        with fine_timer_slack():
            while not ms.done:
                wait_until(sched.deadline, self.now, link.wait, self._drain, tuner=tuner)
                if self._realtime_tick(sched, always):
                    break

    def _realtime_tick(self, sched: Scheduler, always: bool) -> bool:
        """One tick on its deadline; true when the flight is over."""
        ms = self.mission
        now = self.now()
        late = sched.tick(now)
        self._check_interrupts()
        if not self._check_link():
            return True
        self._heartbeat()
        self._timesync()
        self._execute(ms.tick(now))
        if ms.done:
            return True
        self._control_tick(now, late, send_always=always)
        self._status(now)
        return False

    def _run_lockstep(self) -> None:
        ms, link, tel = self.mission, self.link, self.mission.tel
        # From here the clock is the vehicle's: continuous with the wall clock used so far.
        self._lock_base = time.monotonic() - self._mono0
        self._lock_steps = 0
        self.lockstep = True
        self._drain()  # telemetry paced in real time before the switch is old now
        wall_ticks = Intervals()  # wall-clock step rate and jitter; lockstep has no lateness
        # A setpoint or its telemetry lost on the way (rare on loopback): send it again. If it
        # was the telemetry that was lost, the vehicle steps twice for one step of ours; the
        # count is reported (lockstep_resends) and the tests require zero.
        resend_after = 0.25
        while not ms.done:
            now = self.now()
            self._check_interrupts()
            self._heartbeat()
            self._execute(ms.tick(now))
            if ms.done:
                break
            t_wall = time.perf_counter()
            wall_ticks.add(t_wall)
            att0, pos0 = tel.attitude, tel.position
            msg = self._control_tick(now, 0.0, send_always=True)
            # Wait for the telemetry of the next step: a new ATTITUDE and LOCAL_POSITION_NED.
            sent_wall = time.monotonic()
            while True:
                if _newer(tel.attitude, att0) and _newer(tel.position, pos0):
                    break
                link.wait(0.05)
                self._drain_lockstep()
                if ms.done:
                    break
                if time.monotonic() - sent_wall > resend_after and msg is not None:
                    self.lockstep_resends += 1
                    link.send(msg)
                    sent_wall = time.monotonic()
                if not self._check_link():
                    break
                self._check_interrupts()
            self._lock_steps += 1
            self._status(self.now())
        self.sched = None
        self.wall_ticks = wall_ticks

    def _drain_lockstep(self) -> None:
        # Messages of the step being waited for belong to the step's end time.
        for m in self.link.receive():
            if m.get_type() in ("ATTITUDE", "LOCAL_POSITION_NED") and m.get_srcSystem() == self.mission.vehicle.sysid:
                self.telemetry_wall = time.monotonic()
            self._execute(self.mission.handle(m, self.now() + 1.0 / self.cfg.rate_hz))

    def _idle_setpoint(self):
        """What is sent when no setpoint is due but a lockstep vehicle's clock must run."""
        if self._clock_msg is not None:
            return self._clock_msg
        tel = self.mission.tel
        return self.encoder.neutral(tel.yaw_nwu() if tel.attitude is not None else 0.0)

    def _control_tick(self, now: float, late: float, send_always: bool):
        """Build State, run the controller, send the setpoint. Returns the message sent."""
        ms, tel, enc = self.mission, self.mission.tel, self.encoder
        mode = ms.setpoints
        if mode is SetpointMode.NONE:
            if not send_always:
                return None
            msg = self._idle_setpoint()
            self.link.send(msg)
            return msg
        if mode is SetpointMode.NEUTRAL or self.ref is None:
            msg = enc.neutral(tel.yaw_nwu() if tel.attitude is not None else 0.0)
            self.link.send(msg)
            ms.setpoint_sent(now)
            return msg
        # TRACK
        # In lockstep the loop waited for this step's telemetry: it is never old.
        age = 0.0 if self.lockstep else now - min(tel.attitude_t, tel.position_t)
        stale = age > self.stale_s
        held = False
        cmd = None
        ref = self.ref.sample(now)
        state = None
        if stale:
            self.stale_ticks += 1
        else:
            state = self.state_builder.build(tel.attitude, tel.position)
            state_c = self._predicted(state, now)
            dt = 1.0 / self.cfg.rate_hz if (self.lockstep or self.last_update_t is None) else now - self.last_update_t
            try:
                cmd = self.ctrl.update(state_c, ref, dt)
                self.last_update_t = now
            except NonFiniteInput as e:
                cmd = None
                self.say(f"controller refused a non-finite input: {e}", "warn")
        sent = None
        if cmd is not None:
            try:
                sent = enc.encode(cmd, state_c.euler_rad)
            except NonFiniteSetpoint as e:
                self.nonfinite_total += 1
                if self.nonfinite_run == 0:
                    self.say(f"{e}: holding the last safe setpoint", "warn")
                self.nonfinite_run += 1
                held = True
        if sent is not None:
            self.nonfinite_run = 0
            self.last_safe = sent
            self.last_cmd = cmd
        elif self.last_safe is None:
            sent = (enc.neutral(tel.yaw_nwu()), (math.nan,) * 5)
            self.last_safe = sent
        msg, values = sent if sent is not None else self.last_safe
        self.link.send(msg)
        ms.setpoint_sent(now)
        if self.nonfinite_run > max(5, int(0.1 * self.cfg.rate_hz)):
            self.nonfinite_run = 0
            self._execute(ms.fault(now, "the controller kept producing non-finite commands: aborting to hold and land"))
        if state is not None and cmd is not None and self.ref._frozen is None:
            self._log(now, state, ref, cmd, values, age, late, stale, held)
            if self._last_err > self.cfg.max_error_m and not self._diverged:
                self._diverged = True
                self._execute(ms.fault(now, f"diverging: tracking error {self._last_err:.2f} m exceeds "
                                            f"--max-error {self.cfg.max_error_m:g} m: aborting to hold and land"))
        self.last_state = state or self.last_state
        return msg

    def _predicted(self, state: State, now: float) -> State:
        """The state when this tick's setpoint acts (quadlink.companion.predict); real time only."""
        pc = self.cfg.predict
        cmd = self.last_cmd
        if not pc.enabled or self.lockstep or cmd is None or not self.clock_offset.ready:
            return state
        tel, co = self.mission.tel, self.clock_offset
        trip = co.uplink_excess_s + self.round_trip.fastest_s + pc.extra_s
        h_att = co.age(tel.attitude.time_boot_ms / 1000.0, now) + trip
        h_pos = co.age(tel.position.time_boot_ms / 1000.0, now) + trip
        h_att = min(h_att, pc.max_horizon_s)
        h_pos = min(h_pos, pc.max_horizon_s)
        self.horizons.add(h_att)
        a = tel.attitude
        rate = frames.frd_to_flu((a.rollspeed, a.pitchspeed, a.yawspeed))
        lim = self.encoder.rate_limit_rad_s
        rate_c = tuple(max(-lim, min(lim, v)) for v in cmd.rate_d_b_rad_s)
        if self.cfg.setpoint != "rates":
            rate_c = rate  # no commanded rate: hold the measured one
        m = self.cfg.model
        att = predict_state(state, rate, rate_c, cmd.thrust_n, h_att, m, pc.rate_tau_s, pc.step_s)
        pos = predict_state(state, rate, rate_c, cmd.thrust_n, h_pos, m, pc.rate_tau_s, pc.step_s)
        return State(pos.pos_w_m, pos.vel_w_m_s, att.euler_rad, att.euler_rate_rad_s)

    def _log(self, now, st: State, ref: Reference, cmd: Command, values, age, late, stale, held):
        tau = self.ref.tau(now)
        p, rp = st.pos_w_m, ref.pos_w_m
        e = (p[0] - rp[0], p[1] - rp[1], p[2] - rp[2])
        err = math.sqrt(e[0] ** 2 + e[1] ** 2 + e[2] ** 2)
        d = cmd.diag
        self.csv.append((tau, *p, *st.vel_w_m_s, *st.euler_rad, *st.euler_rate_rad_s,
                         *rp, ref.yaw_rad, err, cmd.thrust_n, *cmd.moment_b_nm,
                         *cmd.att_d_euler_rad, *cmd.rate_d_b_rad_s,
                         *(d.c1_hat or NAN6), *(d.rho or NAN6), 1.0 if d.saturated else 0.0,
                         *(d.bias or NAN6),
                         now, self.mission.tel.attitude.time_boot_ms / 1000.0, *ref.vel_w_m_s, *e, *(d.sliding or NAN6),
                         *values, age, late, 1.0 if stale else 0.0, 1.0 if held else 0.0))
        self._last_err = err

    def _status(self, now: float) -> None:
        if self.cfg.status is None:
            return
        w = time.perf_counter()
        if w - self._last_status_wall < 0.25:
            return
        self._last_status_wall = w
        ms = self.mission
        hb = ms.tel.heartbeat
        info = {"phase": ms.phase.value, "t_s": now,
                "tau_s": self.ref.tau(now) if self.ref is not None else None,
                "duration_s": self.cfg.duration_s,
                "err_m": getattr(self, "_last_err", None),
                "alt_m": ms.tel.alt_m,
                "mode": ms.profile.mode_name(hb) if hb is not None else "?",
                "lockstep": self.lockstep,
                "stale_ticks": self.stale_ticks}
        if not self.lockstep and getattr(self, "sched", None) is not None:
            s = self.sched
            recent = s.timing.recent
            info["late_p99_ms"] = 1e3 * sorted(recent)[int(0.99 * (len(recent) - 1))] if recent else None
            info["misses"] = s.misses
        elif self.lockstep:
            wall = time.monotonic() - self._mono0 - self._lock_base
            info["realtime_factor"] = (now - self._lock_base) / wall if wall > 0 else None
        self.cfg.status(info)

    # -------------------------------------------------------------- result

    def _result(self) -> FlightResult:
        fin = self.finished
        if self.link is not None and self.link.signing_rejected and (fin is None or fin.outcome is not Outcome.COMPLETED):
            self.say(f"{self.link.signing_rejected} incoming frames failed the signature check "
                     f"(wrong --signing-key, or the autopilot does not sign?)", "warn")
        outcome = fin.outcome if fin else Outcome.ABORTED
        reason = fin.reason if fin else "the mission did not finish"
        log = self.csv.arrays() if len(self.csv) else None
        loop = self._loop_stats()
        metrics = self._metrics(log, outcome, reason, loop)
        if self.cfg.log_dir is not None:
            d = self.cfg.log_dir
            d.mkdir(parents=True, exist_ok=True)
            if metrics is not None:
                write_json(d / METRICS_NAME, metrics)
            with (d / EVENTS_NAME).open("w") as f:
                for t, level, text in self.events:
                    f.write(f"{t:10.3f} {level:<5} {text}\n")
        return FlightResult(outcome, reason, metrics, log, self.cfg.log_dir, self.lockstep, loop,
                            self.events)

    def _loop_stats(self) -> dict:
        if getattr(self, "sched", None) is not None:
            st = self.sched.stats()
        elif getattr(self, "wall_ticks", None) is not None and self.wall_ticks.n:
            iv = self.wall_ticks
            jitter = iv.jitter_s
            st = {"ticks": iv.n, "period_ms": 1e3 / self.cfg.rate_hz, "deadline_misses": 0,
                  "achieved_hz": None, "lateness_p50_ms": None, "lateness_p99_ms": None,
                  "lateness_max_ms": None, "jitter_ms": None if jitter is None else 1e3 * jitter,
                  "wall_steps_hz": iv.rate_hz}
        else:
            st = {"ticks": 0}
        st.update({"lockstep": self.lockstep, "stale_ticks": self.stale_ticks,
                   "nonfinite_setpoints_held": self.nonfinite_total,
                   "lockstep_resends": self.lockstep_resends,
                   "rate_saturations": self.encoder.rate_saturations if self.encoder else 0,
                   "telemetry_out_of_order": self.out_of_order,
                   "predict_horizon_p50_ms": (1e3 * self.horizons.quantile(0.5) if self.horizons else None),
                   "predict_horizon_max_ms": 1e3 * self.horizons.max if self.horizons else None,
                   "timesync_rtt_min_ms": (1e3 * self.round_trip.fastest_s if self.round_trip.count
                                           else None),
                   "rate_hz": self.cfg.rate_hz})
        if self.lockstep and self._lock_base is not None:
            wall = time.monotonic() - self._mono0 - self._lock_base
            st["sim_s"] = self._lock_steps / self.cfg.rate_hz
            st["realtime_factor"] = st["sim_s"] / wall if wall > 0 else None
        return st

    def _metrics(self, log, outcome: Outcome, reason: str, loop: dict) -> dict | None:
        from quadlink.base.metrics import compute_metrics
        import numpy as np
        cfg = self.cfg
        if log is None or len(log["t"]) == 0:
            return None
        moments = np.column_stack([log["mx_nm"], log["my_nm"], log["mz_nm"]])
        met = compute_metrics(log["t"], log["err_m"], moments, log["thrust_n"],
                              steady_from_s=cfg.steady_from_s, crashed=False)
        d = self.last_cmd.diag if self.last_cmd is not None else None
        truth = {}  # unknown: a real vehicle's drag is what the estimates are for
        if cfg.scenario is not None:
            from quadlink.base.metrics import true_drag_targets
            truth = true_drag_targets(cfg.scenario)
        dt = 1.0 / cfg.rate_hz
        return {
            "controller": cfg.controller,
            "scenario": cfg.scenario.name if cfg.scenario is not None else cfg.trajectory_name,
            "switch": getattr(getattr(self.ctrl, "gains", None), "switch", None),
            "duration_s": float(log["t"][-1] + dt),
            **met,
            "estimates": {"c1_hat": list(d.c1_hat) if d and d.c1_hat else None,
                          "rho": list(d.rho) if d and d.rho else None},
            "true_drag_over_inertia": truth,
            "bias_estimates": list(d.bias) if d and d.bias else None,
            "true_bias": cfg.scenario.bias_targets() if cfg.scenario is not None else None,
            "crash": None,
            "wall_s": time.perf_counter() - self._wall0,
            "flight": {"outcome": outcome.name.lower(), "exit_code": outcome.exit_code,
                       "reason": reason, "setpoint": cfg.setpoint, "rate_hz": cfg.rate_hz,
                       "url": cfg.url, "loop": loop},
        }


def _is_signed_frame(msg) -> bool:
    """A MAVLink 2 frame with the signed flag (whether or not we can check the signature)."""
    buf = msg.get_msgbuf()
    return len(buf) > 2 and buf[0] == 0xFD and bool(buf[2] & 0x01)


def _newer(msg, old) -> bool:
    """A telemetry message stamped after `old` (vehicle time; ms resolution suffices up to the
    500 Hz maximum rate)."""
    return msg is not None and (old is None or msg.time_boot_ms > old.time_boot_ms)


def fly(cfg: FlyConfig) -> FlightResult:
    """Connect, fly, hand back: the function `quadlink fly` and the tests call."""
    return Flight(cfg).run()
