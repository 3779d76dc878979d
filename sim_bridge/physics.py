"""The vehicle's physics: mixer + model + disturbance + ground, stepped at a fixed rate.

No network, no clock: `step()` advances by `dt_s` with the last command held (zero-order hold),
so the offline simulation and the MAVLink vehicle fly exactly the same physics.

Ground contact: z = 0 is the ground. A vehicle on the ground whose thrust does not exceed its
weight rests there (level, no motion). A touchdown faster than `crash_speed_m_s` or more tilted
than `crash_tilt_rad` is a crash: the physics freezes and reports why.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .disturbances import NoDisturbance
from .dynamics import make_rk4
from .mixer import mix
from .params import VehicleParams


@dataclass(frozen=True, slots=True)
class Crash:
    t_s: float
    reason: str


class Physics:
    def __init__(self, params: VehicleParams, disturbance=None, dt_s: float = 1e-3,
                 x0=None, t0_s: float = 0.0):
        if not (0.0 < dt_s <= 0.05):
            raise ValueError(f"physics step dt_s must be in (0, 0.05] s, not {dt_s!r}")
        self.p = params
        self._rk4 = make_rk4(params)
        self._cos_flip = math.cos(params.flip_tilt_rad)
        self._weight = params.mass_kg * params.g_m_s2
        self.disturbance = disturbance
        self.dt_s = dt_s
        self.t_s = t0_s
        self.x = tuple(float(v) for v in (x0 if x0 is not None else (0.0,) * 12))
        if len(self.x) != 12:
            raise ValueError("initial state must have 12 entries")
        self.landed = self.x[2] <= 0.0
        self.crash: Crash | None = None
        self.applied = (0.0, 0.0, 0.0, 0.0, 0.0)  # (u1..u4, omega_r) the rotors really give
        self.saturated = False
        self._cmd = (0.0, 0.0, 0.0, 0.0)

    @property
    def disturbance(self):
        """d(t) -> 6-tuple, or None."""
        return self._disturbance

    @disturbance.setter
    def disturbance(self, d) -> None:
        self._disturbance = d
        # the stepper's unrolled path is for "no disturbance"; NoDisturbance() is that too
        self._dist = None if isinstance(d, NoDisturbance) else d

    def set_command(self, thrust_n: float, mx: float, my: float, mz: float) -> None:
        """Hold (u1, u2, u3, u4) in NWU/FLU from now on. Non-finite values are refused:
        the previous command stays (the caller decides what a refusal means)."""
        if not math.isfinite(thrust_n + mx + my + mz):  # one test for the common case
            for v in (thrust_n, mx, my, mz):
                if not math.isfinite(v):
                    raise ValueError(f"non-finite actuator command {(thrust_n, mx, my, mz)!r}")
        self._cmd = (thrust_n, mx, my, mz)
        self.applied, self.saturated = mix(thrust_n, mx, my, mz, self.p)

    def step(self) -> None:
        if self.crash is not None:
            self.t_s += self.dt_s
            return
        p = self.p
        u = self.applied
        if self.landed and u[0] <= self._weight:
            # Resting on the ground: the legs take the weight, the vehicle stays level.
            x = self.x
            self.x = (x[0], x[1], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, x[8], 0.0, 0.0, 0.0)
            self.t_s += self.dt_s
            return
        x = self._rk4(self.t_s, self.x, u, self.dt_s, self._dist)
        self.t_s += self.dt_s
        if not math.isfinite(sum(x)):  # NaN and inf both propagate through the sum
            self.crash = Crash(self.t_s, "state became non-finite")
            return
        if x[2] <= 0.0:
            tilt = tilt_rad(x[6], x[7])
            if not self.landed:
                if -x[5] > p.crash_speed_m_s:
                    self.crash = Crash(self.t_s, f"touchdown at {-x[5]:.2f} m/s (limit {p.crash_speed_m_s:.2f} m/s)")
                elif tilt > p.crash_tilt_rad:
                    self.crash = Crash(self.t_s, f"touchdown tilted {math.degrees(tilt):.0f} deg (limit {math.degrees(p.crash_tilt_rad):.0f} deg)")
            self.landed = True
            x = (x[0], x[1], 0.0, x[3], x[4], max(x[5], 0.0)) + x[6:]
            if self.crash is not None:
                x = (x[0], x[1], 0.0) + (0.0,) * 3 + x[6:9] + (0.0,) * 3
        else:
            self.landed = False
            if math.cos(x[6]) * math.cos(x[7]) < self._cos_flip:
                tilt = tilt_rad(x[6], x[7])
                self.crash = Crash(self.t_s, f"flipped: tilt {math.degrees(tilt):.0f} deg in flight")
        self.x = x

    def run(self, duration_s: float) -> None:
        for _ in range(max(0, round(duration_s / self.dt_s))):
            self.step()


def tilt_rad(phi: float, theta: float) -> float:
    """Angle between body z and world z."""
    c = math.cos(phi) * math.cos(theta)
    return math.acos(max(-1.0, min(1.0, c)))
