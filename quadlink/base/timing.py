"""A flight's timing, checked in one place, so that scenarios, sweeps and `fly` agree on what a
valid duration, steady window and control rate are.

The controller runs every n-th physics step (n whole): a control rate that does not divide the
physics rate would fly at another rate than the one every record of the flight says (300 Hz
at a 1 kHz physics rate flies every third step, at 333 Hz).

    check_timing(30.0, 10.0, 300.0, 1000.0, where=lambda key: f"my.toml: key 'timing.{key}'")
    -> ConfigError: my.toml: key 'timing.control_rate_hz': 300 Hz does not divide ...

`where(key)` names a field in the message (a file, line and key; a flag such as --duration);
by default the message names the bare field.
"""
from __future__ import annotations

import math
from typing import Callable

from .config import ConfigError

Where = Callable[[str], str]

# A rate whose period is a whole number of physics steps to within this (relative): TOML
# cannot write 1000/3 exactly, and a float rate read back from JSON is off by an ulp or so.
WHOLE_STEPS_REL_TOL = 1e-9


def _at(where: Where | None, key: str) -> str:
    return where(key) if where is not None else key


def control_rates(physics_rate_hz: float) -> list[float]:
    """The whole-hertz control rates that divide `physics_rate_hz`, highest first (1 kHz:
    1000, 500, 250, 200, 125, 100, 50, 40, 25, 20, 10, 8, 5, 4, 2, 1). Empty if the physics
    rate is not a whole number of hertz."""
    p = physics_rate_hz
    if not (math.isfinite(p) and p >= 1 and p == int(p)):
        return []
    p = int(p)
    return [float(r) for r in range(p, 0, -1) if p % r == 0]


def _rates_text(physics_rate_hz: float) -> str:
    rates = control_rates(physics_rate_hz)
    if not rates:
        return f"{physics_rate_hz:g} Hz / n for a whole n"
    return ", ".join(f"{r:g}" for r in rates) + " Hz"


def check_control_rate(control_rate_hz: float, physics_rate_hz: float, *,
                       where: Where | None = None, key: str = "control_rate_hz") -> None:
    """ConfigError unless the controller can run at exactly `control_rate_hz`: every n-th
    physics step for a whole n, so between 1 Hz and the physics rate."""
    at = _at(where, key)
    r, p = control_rate_hz, physics_rate_hz
    if not (math.isfinite(r) and 1.0 <= r <= p):
        raise ConfigError(f"{at}: {r:g} Hz is outside [1, {p:g}] Hz (at most the physics rate); "
                          f"valid rates: {_rates_text(p)}")
    n = p / r
    if abs(n - round(n)) > WHOLE_STEPS_REL_TOL * n:
        raise ConfigError(f"{at}: {r:g} Hz does not divide the physics rate {p:g} Hz (it would "
                          f"fly at {p / round(n):g} Hz); valid rates: {_rates_text(p)}")


def check_timing(duration_s: float, steady_from_s: float, control_rate_hz: float | None = None,
                 physics_rate_hz: float | None = None, *, where: Where | None = None) -> None:
    """ConfigError naming the first field that is wrong, in the order a reader would fix them:
    the physics rate, the duration, the steady window (after 0, before the end: the steady
    metrics need some flight in it), then the control rate (checked only with both rates)."""
    if physics_rate_hz is not None and not (math.isfinite(physics_rate_hz) and physics_rate_hz > 0):
        raise ConfigError(f"{_at(where, 'physics_rate_hz')}: must be a positive number of hertz, "
                          f"got {physics_rate_hz:g}")
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise ConfigError(f"{_at(where, 'duration_s')}: must be a positive number of seconds, "
                          f"got {duration_s:g}")
    if not (math.isfinite(steady_from_s) and 0 < steady_from_s < duration_s):
        raise ConfigError(f"{_at(where, 'steady_from_s')}: must lie inside (0, duration_s) = "
                          f"(0, {duration_s:g}) s, got {steady_from_s:g}: the steady metrics are "
                          f"over t >= steady_from_s")
    if control_rate_hz is not None and physics_rate_hz is not None:
        check_control_rate(control_rate_hz, physics_rate_hz, where=where)
