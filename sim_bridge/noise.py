"""Seeded Gaussian measurement noise on the 12-state (what a state estimator would report)."""
from __future__ import annotations

import random
from dataclasses import dataclass


@dataclass(frozen=True)
class NoiseSpec:
    pos_m: float = 0.0
    vel_m_s: float = 0.0
    angle_rad: float = 0.0
    rate_rad_s: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("pos_m", "vel_m_s", "angle_rad", "rate_rad_s"):
            v = getattr(self, name)
            if not (v >= 0.0 and v < float("inf")):
                raise ValueError(f"noise {name} is a standard deviation: must be >= 0 and finite, not {v!r}")

    @property
    def is_zero(self) -> bool:
        return not (self.pos_m or self.vel_m_s or self.angle_rad or self.rate_rad_s)


class MeasurementNoise:
    def __init__(self, spec: NoiseSpec):
        self.spec = spec
        self._rng = random.Random(spec.seed)
        s = spec
        self._sigmas = (s.pos_m,) * 3 + (s.vel_m_s,) * 3 + (s.angle_rad,) * 3 + (s.rate_rad_s,) * 3

    def apply(self, x):
        if self.spec.is_zero:
            return tuple(x)
        g = self._rng.gauss
        return tuple(xi + g(0.0, s) if s else xi for xi, s in zip(x, self._sigmas))
