"""Latency compensation: the telemetry's age, and the state predicted to when a setpoint acts.

On a slow link (ARCHITECTURE.md "Reliability": up to 20 ms +- 10 ms each way) the attitude
layer's loop (rate setpoint eta_dot_d - c0 e, c0 = 15 1/s) closes through both link
directions: ~40-60 ms of dead time costs ~35-50 deg of phase at 15 rad/s and, with 20 % loss,
the flight oscillates at ~2.3 Hz and flips (docs/reliability.md). The fix is a predictor:

  * `ClockOffset` tracks offset = arrival time (companion clock) - time_boot_ms over a sliding
    window. Its minimum is the clock offset plus the fastest one-way trip; a sample's excess
    over that minimum is how much longer than the fastest trip it took. `age(t_vehicle, now)`
    is then the telemetry's age beyond the fastest trip, and the window's median excess is the
    typical one-way excess: the estimate of how much longer than its fastest trip the setpoint
    will take (a symmetric link is assumed for the excess).
  * `RoundTrip` keeps the fastest TIMESYNC round trip over a longer window: the two fastest
    one-way trips together (plus the vehicle's reply latency), which the offsets cannot see.
    Horizon = age beyond the fastest downlink trip + typical uplink excess + fastest round
    trip, i.e. the sample's full age plus the setpoint's trip, without assuming the fastest
    trips are symmetric.
  * `predict_state` steps the paper's rigid-body model (controllers' ModelParams, never the
    simulator's code) over the horizon: body rates relax to the last commanded rates with the
    autopilot's rate-loop time constant, Euler angles follow through W(eta), velocity follows
    the last commanded collective along the body z axis minus gravity and the model's linear
    drag, position follows velocity. Euler steps of at most 5 ms.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from controllers.params import ModelParams
from controllers.types import State

from quadlink.base import frames
from quadlink.base.stats import SlidingMin


@dataclass(frozen=True)
class PredictConfig:
    enabled: bool = True
    window_s: float = 2.0          # clock-offset window [s]
    max_horizon_s: float = 0.1     # never predict further than this beyond extra_s [s]
    rate_tau_s: float = 0.02       # the autopilot's rate loop as a first-order lag [s]
    step_s: float = 0.005          # largest integration step [s]
    extra_s: float = 0.0           # added to every horizon (a known fixed latency) [s]
    position_extra_s: float = 0.0  # added to the position's horizon only (its estimate's delay) [s]
    timesync_hz: float = 10.0      # TIMESYNC requests for the round trip (0: none) [Hz]
    rtt_window_s: float = 10.0     # fastest-round-trip window [s]

    def __post_init__(self):
        for name, what in (("extra_s", "delay"), ("rate_tau_s", "time constant"), ("position_extra_s", "delay")):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 0.5):
                raise ValueError(f"{name} = {v!r} is not a time in [0, 0.5] s: give the autopilot's "
                                 f"measured {what} in seconds (docs/autopilots.md)")


class RoundTrip:
    """Fastest TIMESYNC round trip [s] over a sliding window (0 until the first reply)."""

    def __init__(self, window_s: float = 10.0):
        self.window_s = window_s
        self._min = SlidingMin(window_s)
        self.count = 0

    def add(self, now_s: float, rtt_s: float) -> None:
        if not (0.0 <= rtt_s < 1.0):
            return
        self._min.add(now_s, rtt_s)
        self.count += 1

    @property
    def fastest_s(self) -> float:
        v = self._min.value
        return 0.0 if v is None else v


class ClockOffset:
    """Sliding-window statistics of (arrival - time_boot) [s], one sample per telemetry message.

    Read every tick: the minimum is kept incrementally (SlidingMin); the median excess, a
    slow statistic of ~1000 samples, is re-sorted at most every `median_every_s` (sorting
    every tick cost ~4 % of a core at 250 Hz)."""

    def __init__(self, window_s: float = 2.0, maxlen: int = 4096, median_every_s: float = 0.1):
        self.window_s = window_s
        self._s: deque = deque(maxlen=maxlen)   # (arrival, offset)
        self._lo = SlidingMin(window_s)
        self._median_excess = 0.0
        self._median_every_s = median_every_s
        self._median_at = -math.inf             # arrival time of the last median

    def add(self, arrival_s: float, t_vehicle_s: float) -> None:
        s = self._s
        off = arrival_s - t_vehicle_s
        if s and abs(off - s[-1][1]) > 1.0:
            s.clear()  # the vehicle's clock jumped by more than 1 s (a reboot): start over
            self._lo.clear()
            self._median_at = -math.inf
        s.append((arrival_s, off))
        while s and s[0][0] < arrival_s - self.window_s:
            s.popleft()
        self._lo.add(arrival_s, off)
        if arrival_s - self._median_at >= self._median_every_s:
            offs = sorted(o for _, o in s)
            self._median_excess = offs[len(offs) // 2] - self._lo.value
            self._median_at = arrival_s

    @property
    def ready(self) -> bool:
        return len(self._s) >= 10

    def age(self, t_vehicle_s: float, now_s: float) -> float:
        """Time since the sample was taken, beyond the fastest one-way trip [s] (>= 0)."""
        lo = self._lo.value
        if lo is None:
            return 0.0
        return max(0.0, now_s - (t_vehicle_s + lo))

    @property
    def uplink_excess_s(self) -> float:
        """Typical one-way excess over the fastest trip: the setpoint's expected extra trip [s]."""
        return self._median_excess


def _body_z_nwu(phi: float, theta: float, psi: float):
    sf, cf, st, ct, ss, cs = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta), math.sin(psi), math.cos(psi)
    return (cs * st * cf + ss * sf, ss * st * cf - cs * sf, ct * cf)


def predict_state(state: State, body_rate_flu, cmd_rate_flu, thrust_n: float, horizon_s: float,
                  model: ModelParams, rate_tau_s: float = 0.02, step_s: float = 0.005) -> State:
    """`state` (NWU, Euler rates) `horizon_s` later under the last command (rates FLU, thrust N)."""
    if horizon_s <= 0.0:
        return state
    n = max(1, int(math.ceil(horizon_s / step_s)))
    h = horizon_s / n
    x, y, z = state.pos_w_m
    vx, vy, vz = state.vel_w_m_s
    phi, th, psi = state.euler_rad
    p, q, r = body_rate_flu
    pc, qc, rc = cmd_rate_flu
    m = model.mass_kg
    a = thrust_n / m
    kx, ky, kz = model.kfx_n_s_m / m, model.kfy_n_s_m / m, model.kfz_n_s_m / m
    g = model.g_m_s2
    k = 1.0 - math.exp(-h / rate_tau_s) if rate_tau_s > 0.0 else 1.0
    for _ in range(n):
        bx, by, bz = _body_z_nwu(phi, th, psi)
        ax, ay, az = a * bx - kx * vx, a * by - ky * vy, a * bz - g - kz * vz
        x += h * vx + 0.5 * h * h * ax
        y += h * vy + 0.5 * h * h * ay
        z += h * vz + 0.5 * h * h * az
        vx += h * ax
        vy += h * ay
        vz += h * az
        # rates relax toward the command over the step; angles integrate the step's mean rate
        p1, q1, r1 = p + k * (pc - p), q + k * (qc - q), r + k * (rc - r)
        dphi, dth, dpsi = frames.body_rates_to_euler_rates((phi, th, psi), (0.5 * (p + p1), 0.5 * (q + q1), 0.5 * (r + r1)))
        phi += h * dphi
        th += h * dth
        psi += h * dpsi
        p, q, r = p1, q1, r1
    er = frames.body_rates_to_euler_rates((phi, th, psi), (p, q, r))
    return State((x, y, z), (vx, vy, vz), (phi, th, psi), tuple(er))


def predicted_state(flight, state: State, now: float) -> tuple[State, float]:
    """The state when this tick's setpoint acts, for the flight's loop
    (quadlink.companion.offboard), and how far after `now` that instant is [s]: the law's
    reference is taken there, or the vehicle would run that far behind it. Real time only;
    the state as measured (and 0) until the clock offset is known. The horizon used is added
    to `flight.horizons`."""
    pc = flight.cfg.predict
    cmd = flight.last_cmd
    if not pc.enabled or flight.lockstep or cmd is None or not flight.clock_offset.ready:
        return state, 0.0
    tel, co = flight.mission.tel, flight.clock_offset
    trip = co.uplink_excess_s + flight.round_trip.fastest_s + pc.extra_s
    cap = pc.max_horizon_s + pc.extra_s  # the dead time told, plus at most max_horizon_s of the link's
    age_pos = co.age(tel.position.time_boot_ms / 1000.0, now)
    h_att = min(co.age(tel.attitude.time_boot_ms / 1000.0, now) + trip, cap)
    h_pos = min(age_pos + trip, cap) + pc.position_extra_s
    flight.horizons.add(h_att)
    a = tel.attitude
    rate = frames.frd_to_flu((a.rollspeed, a.pitchspeed, a.yawspeed))
    lim = flight.encoder.rate_limit_rad_s
    rate_c = tuple(max(-lim, min(lim, v)) for v in cmd.rate_d_b_rad_s)
    if flight.cfg.mission.setpoint != "rates":
        rate_c = rate  # no commanded rate: hold the measured one
    m = flight.cfg.model
    att = predict_state(state, rate, rate_c, cmd.thrust_n, h_att, m, pc.rate_tau_s, pc.step_s)
    pos = predict_state(state, rate, rate_c, cmd.thrust_n, h_pos, m, pc.rate_tau_s, pc.step_s)
    # the predicted position describes the estimate's instant (now - age_pos, less its own
    # delay, which h_pos adds back) plus h_pos
    lead = max(0.0, min(age_pos + trip, cap) - age_pos)
    return State(pos.pos_w_m, pos.vel_w_m_s, att.euler_rad, att.euler_rate_rad_s), lead


def estimate_age(flight, now: float) -> float:
    """How long before `now` the position estimate in hand was taken [s] (beyond the fastest
    one-way trip): the instant a logged row compares with the reference. 0 in lockstep (the
    step waited for it) and until the clock offset is known."""
    if flight.lockstep or not flight.clock_offset.ready:
        return 0.0
    return flight.clock_offset.age(flight.mission.tel.position.time_boot_ms / 1000.0, now)
