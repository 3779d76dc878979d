"""The vehicle's physics: mixer + model + disturbance + wind + ground, stepped at a fixed rate.

No network, no clock: `step()` advances by `dt_s` with the last command held (zero-order hold),
so the offline simulation and the MAVLink vehicle fly exactly the same physics.

Ground contact: z = 0 is the ground. A vehicle on the ground whose thrust does not exceed its
weight rests there (level, no motion). A touchdown faster than `crash_speed_m_s` or more tilted
than `crash_tilt_rad` is a crash: the physics freezes and reports why.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import kernel as K
from .disturbances import compile_disturbance
from .params import VehicleParams


@dataclass(frozen=True, slots=True)
class Crash:
    t_s: float
    reason: str


_NO_PARTS = compile_disturbance(None)


class Physics:
    """The physics state lives in one float array stepped by the compiled `kernel.physics_step`
    (the offline engine runs the same function for a whole flight)."""

    def __init__(self, params: VehicleParams, disturbance=None, dt_s: float = 1e-3,
                 x0=None, t0_s: float = 0.0, wind=None):
        if not (0.0 < dt_s <= 0.05):
            raise ValueError(f"physics step dt_s must be in (0, 0.05] s, not {dt_s!r}")
        K.warm()
        self.p = params
        self._P = K.vehicle_block(params)
        self.dt_s = dt_s
        x = tuple(float(v) for v in (x0 if x0 is not None else (0.0,) * 12))
        if len(x) != 12:
            raise ValueError("initial state must have 12 entries")
        self._ps = np.zeros(K.N_STATE)
        self._ps[K.S_X:K.S_X + 12] = x
        self._ps[K.S_T] = t0_s
        self._ps[K.S_LANDED] = 1.0 if x[2] <= 0.0 else 0.0
        self._d = np.zeros(K.N_D)
        self._xo = np.zeros(K.N_WORK)
        self.x = x
        self.crash: Crash | None = None
        self.disturbance = disturbance
        self.wind = wind
        self._cmd = (0.0, 0.0, 0.0, 0.0)

    @property
    def disturbance(self):
        """d(t) -> 6-tuple, or None."""
        return self._disturbance

    @disturbance.setter
    def disturbance(self, d) -> None:
        self._disturbance = d
        # one of sim_bridge.disturbances' models runs compiled; any other callable is
        # evaluated here, three times a step
        self._compiled = compile_disturbance(d)
        self._python_dist = d if self._compiled is None else None
        self._has_dist = self._compiled is not None and self._compiled[0].shape[0] > 0
        if self._compiled is None:
            self._compiled = _NO_PARTS
        self._d[K.D_DIST:K.D_WIND] = 0.0

    @property
    def wind(self):
        """w(t) -> (wx, wy, wz, ...) [m/s, world NWU] (the first three entries used), or None:
        the drag acts on the airspeed v - w (sim_bridge.dynamics)."""
        return self._wind

    @wind.setter
    def wind(self, w) -> None:
        self._wind = w
        c = compile_disturbance(w)
        self._python_wind = w if c is None else None
        self._has_wind = c is not None and c[0].shape[0] > 0
        self._wind_c = _NO_PARTS if c is None else c
        self._d[K.D_WIND:K.N_D] = 0.0

    @property
    def t_s(self) -> float:
        return float(self._ps[K.S_T])

    @property
    def landed(self) -> bool:
        return bool(self._ps[K.S_LANDED])

    @property
    def applied(self) -> tuple:
        """(u1..u4, omega_r) the rotors really give."""
        return tuple(self._ps[K.S_U:K.S_U + 5].tolist())

    @property
    def saturated(self) -> bool:
        return bool(self._ps[K.S_SAT])

    def set_command(self, thrust_n: float, mx: float, my: float, mz: float) -> None:
        """Hold (u1, u2, u3, u4) in NWU/FLU from now on. Non-finite values are refused:
        the previous command stays (the caller decides what a refusal means)."""
        if not math.isfinite(thrust_n + mx + my + mz):  # one test for the common case
            for v in (thrust_n, mx, my, mz):
                if not math.isfinite(v):
                    raise ValueError(f"non-finite actuator command {(thrust_n, mx, my, mz)!r}")
        self._cmd = (thrust_n, mx, my, mz)
        K.set_command(self._ps, self._P, float(thrust_n), float(mx), float(my), float(mz))

    def step(self) -> None:
        ps = self._ps
        if self.crash is not None:
            ps[K.S_T] += self.dt_s
            return
        if self._has_dist:
            parts, idx, terms = self._compiled
            K.disturbance3(ps[K.S_T], self.dt_s, 0.0, parts, idx, terms, self._d)
        elif self._python_dist is not None:
            t, h, f = ps[K.S_T], self.dt_s, self._python_dist
            self._d[K.D_DIST:K.D_WIND] = (*f(t), *f(t + 0.5 * h), *f(t + h))
        if self._has_wind:
            K.wind3(ps[K.S_T], self.dt_s, 0.0, *self._wind_c, self._d)
        elif self._python_wind is not None:
            self._d[K.D_WIND:K.N_D] = wind_samples(self._python_wind, ps[K.S_T], self.dt_s)
        K.physics_step(ps, self._P, self._d, self.dt_s, self._xo)
        self.x = tuple(ps[K.S_X:K.S_X + 12].tolist())
        if ps[K.S_CRASH]:
            self.crash = Crash(float(ps[K.S_CRASH_T]),
                               K.crash_reason(int(ps[K.S_CRASH]), float(ps[K.S_CRASH_V]), self.p))

    def run(self, duration_s: float) -> None:
        for _ in range(max(0, round(duration_s / self.dt_s))):
            self.step()


def wind_samples(w, t: float, h: float) -> tuple:
    """A wind callable at t, t + h/2, t + h as the kernel takes it: (wx, wy, wz, 0, 0, 0) each."""
    out = ()
    for tt in (t, t + 0.5 * h, t + h):
        v = w(tt)
        out += (v[0], v[1], v[2], 0.0, 0.0, 0.0)
    return out


def tilt_rad(phi: float, theta: float) -> float:
    """Angle between body z and world z."""
    c = math.cos(phi) * math.cos(theta)
    return math.acos(max(-1.0, min(1.0, c)))
