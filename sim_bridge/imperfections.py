"""What makes the bundled vehicle less than ideal, as identification must see it
(sim.toml [imperfections]; docs/vehicle.md "Imperfections"). Every setting 0: the ideal
vehicle, flown bit for bit as without this module.

- `rate_loop_delay_s`: an accepted offboard setpoint reaches the inner loops this much later
  (sim_bridge.autopilot.setpoints); rounded to the 1 ms physics step, then acted on at the next
  250 Hz control tick as always.
- `motor_tau_s`: each rotor's thrust follows its command through a first-order lag
  (`LaggedPhysics`, discretised exactly over each 1 ms step).
- `telemetry_latency_s`: the state-derived telemetry describes the vehicle this long ago,
  stamped with that sample's time (sim_bridge.sim_vehicle); rounded to the physics step.
- `hover_param_error`: the hover thrust the autopilot serves (MPC_THR_HOVER / MOT_THST_HOVER)
  and its own position loops believe is the truth's times (1 + this), as a user-set or
  half-learned parameter is (sim_bridge.vehicle_config, sim_bridge.sim_vehicle).
- `wander_m`, `wander_z_m`, `wander_tau_s`, `wander_seed`: the position estimate is the truth
  plus a seeded, stationary, second-order Gauss-Markov offset per axis (`Wander`), velocity
  its exact derivative; the autopilot's own loops and its telemetry use the estimate.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from . import kernel as K
from .physics import Physics

MAX_DELAY_S = {"rate_loop_delay_s": 0.25,  # below the companion's 0.5 s of priming before OFFBOARD
               "motor_tau_s": 0.5, "telemetry_latency_s": 0.5}
WANDER_BOUND = 4.0  # the offset is reflected at this many RMS: bounded, never a random walk


@dataclass(frozen=True)
class Imperfections:
    rate_loop_delay_s: float = 0.0    # setpoint received -> the inner loops act on it [s]
    motor_tau_s: float = 0.0          # first-order lag of each rotor's thrust [s]
    telemetry_latency_s: float = 0.0  # telemetry describes the state this long ago [s]
    hover_param_error: float = 0.0    # served and believed hover thrust = truth x (1 + this)
    wander_m: float = 0.0             # RMS of the estimate's offset from the truth, x and y each [m]
    wander_z_m: float = 0.0           # ... and in z [m]
    wander_tau_s: float = 20.0        # the offset's time constant [s] (autocorrelation (1 + t/tau) e^(-t/tau))
    wander_seed: int = 0              # the offset's random sequence (same seed, same wander)

    def __post_init__(self) -> None:
        for name, hi in MAX_DELAY_S.items():
            v = getattr(self, name)
            if not (0.0 <= v <= hi):
                raise ValueError(f"{name} must be in [0, {hi:g}] s (0: none), not {v!r}")
        if not (-0.5 <= self.hover_param_error <= 0.5):
            raise ValueError(f"hover_param_error must be a fraction in [-0.5, 0.5] (0: the truth; 0.07: "
                             f"7 % above it), not {self.hover_param_error!r}")
        for name in ("wander_m", "wander_z_m"):
            v = getattr(self, name)
            if not (0.0 <= v <= 100.0):
                raise ValueError(f"{name} must be in [0, 100] m (0: the estimate is the truth), not {v!r}")
        if not (0.1 <= self.wander_tau_s <= 3600.0):
            raise ValueError(f"wander_tau_s must be in [0.1, 3600] s, not {self.wander_tau_s!r}")
        if not (0 <= self.wander_seed < 2 ** 63):
            raise ValueError(f"wander_seed must be a whole number >= 0, not {self.wander_seed!r}")

    @property
    def wanders(self) -> bool:
        return self.wander_m > 0.0 or self.wander_z_m > 0.0

    def describe(self) -> str:
        """The ones that are on, in a few words ("" for the ideal vehicle)."""
        parts = [f"{what} {1e3 * v:g} ms" for what, v in (
            ("rate-loop delay", self.rate_loop_delay_s), ("motor lag", self.motor_tau_s),
            ("telemetry latency", self.telemetry_latency_s)) if v > 0.0]
        if self.hover_param_error != 0.0:
            parts.append(f"hover parameter {100.0 * self.hover_param_error:+g} %")
        if self.wanders:
            parts.append(f"estimate wander {self.wander_m:g}/{self.wander_z_m:g} m (xy/z) "
                         f"tau {self.wander_tau_s:g} s seed {self.wander_seed}")
        return ", ".join(parts)


def steps_of(seconds: float, dt_s: float) -> int:
    """A delay in whole physics steps (rounded to the nearest)."""
    return int(round(seconds / dt_s))


# --------------------------------------------------------------------------- motor lag

@njit(cache=True)
def motor_lag(ps, o, target, lagged, a, beta):
    """Before one physics step: the rotors' lagged (u1..u4, omega_r) move towards the command
    `target`; what the step applies, ps[o:o+5], is their exact mean over the step
    (a = e^(-h/tau), beta = tau/h (1 - a)), so the thrust integrates as the continuous lag
    does. (`o` is kernel.S_U, passed in: numba's cache stamps this file alone, so a compiled
    function here must not read another file's constants.)"""
    for i in range(5):
        c = target[i]
        s = lagged[i]
        ps[o + i] = c + (s - c) * beta
        lagged[i] = c + (s - c) * a


class LaggedPhysics(Physics):
    """`Physics` whose rotors follow their command through a first-order lag of `tau_s`
    (per rotor thrust; the forces and moments are linear in it). Mixing and clipping are
    the command's; ground contact and the landed test see the lagged thrust."""

    def __init__(self, params, tau_s: float, **kw):
        super().__init__(params, **kw)
        h = self.dt_s
        a = math.exp(-h / tau_s)
        self._a, self._beta = a, tau_s / h * (1.0 - a)
        self._target = np.zeros(5)
        self._lagged = np.zeros(5)
        motor_lag(self._ps, K.S_U, self._target, self._lagged, 1.0, 1.0)  # compiled now, not mid-flight

    def set_command(self, thrust_n: float, mx: float, my: float, mz: float) -> None:
        applied = self._ps[K.S_U:K.S_U + 5].copy()
        super().set_command(thrust_n, mx, my, mz)
        self._target[:] = self._ps[K.S_U:K.S_U + 5]
        self._ps[K.S_U:K.S_U + 5] = applied  # the rotors have not moved yet

    def step(self) -> None:
        if self.crash is None:
            motor_lag(self._ps, K.S_U, self._target, self._lagged, self._a, self._beta)
        super().step()


# --------------------------------------------------------------------------- estimate wander

@njit(cache=True)
def wander_block(s, phi, chol, noise, sigma, out):
    """n steps of three independent critically damped second-order Gauss-Markov processes:
    s[axis] = (offset, its rate), advanced by the exact transition phi and the Cholesky
    factor chol of its noise; each offset reflected at WANDER_BOUND * sigma[axis].
    out[k] = (ox, oy, oz, vx, vy, vz) at step k of the block."""
    for k in range(noise.shape[0]):
        for j in range(3):
            p, v = s[j, 0], s[j, 1]
            out[k, j] = p
            out[k, 3 + j] = v
            w0, w1 = noise[k, j, 0], noise[k, j, 1]
            pn = phi[0, 0] * p + phi[0, 1] * v + sigma[j] * chol[0, 0] * w0
            vn = phi[1, 0] * p + phi[1, 1] * v + sigma[j] * (chol[1, 0] * w0 + chol[1, 1] * w1)
            b = WANDER_BOUND * sigma[j]
            if pn > b:
                pn, vn = 2.0 * b - pn, -vn
            elif pn < -b:
                pn, vn = -2.0 * b - pn, -vn
            s[j, 0], s[j, 1] = pn, vn


def _step_noise(r: float, tau: float) -> np.ndarray:
    """Covariance of one step's noise per unit sigma, P - phi P phi^T with the stationary
    P = diag(1, 1/tau^2) and r = h/tau, in closed form (the direct difference loses all digits
    of the offset's entry, ~(4/3) r^3, for long time constants)."""
    e2 = math.exp(-2.0 * r)
    if r < 0.1:  # 1 - e^(-2r) (1 + 2r + 2r^2) = -sum_{n>=3} c_n r^n
        q00, fact = 0.0, [1.0]
        for n in range(1, 24):
            fact.append(fact[-1] * n)
        for n in range(3, 24):
            c = (-2.0) ** n / fact[n] + 2.0 * (-2.0) ** (n - 1) / fact[n - 1] + 2.0 * (-2.0) ** (n - 2) / fact[n - 2]
            q00 -= c * r ** n
    else:
        q00 = 1.0 - e2 * (1.0 + 2.0 * r + 2.0 * r * r)
    q01 = 2.0 * r * r * e2 / tau
    q11 = (-math.expm1(-2.0 * r) + e2 * (2.0 * r - 2.0 * r * r)) / tau ** 2
    return np.array([[q00, q01], [q01, q11]])


class Wander:
    """The estimate's offset from the truth at every physics step since boot (NWU, m and m/s),
    generated a block of 1000 steps at a time from `seed`. Stationary from the first step:
    RMS `sigma` per axis, rate RMS sigma / tau, autocorrelation (1 + t/tau) e^(-t/tau)."""

    BLOCK = 1000

    def __init__(self, imp: Imperfections, dt_s: float):
        tau = imp.wander_tau_s
        self.sigma = np.array([imp.wander_m, imp.wander_m, imp.wander_z_m])
        e = math.exp(-dt_s / tau)
        r = dt_s / tau
        self._phi = e * np.array([[1.0 + r, dt_s], [-r / tau, 1.0 - r]])
        self._chol = np.linalg.cholesky(_step_noise(r, tau))
        self._rng = np.random.default_rng(imp.wander_seed)
        self._s = self._rng.standard_normal((3, 2)) * np.array([1.0, 1.0 / tau]) * self.sigma[:, None]
        self._blocks = {}  # block index -> (BLOCK, 6) offsets; the last two kept
        self._next = 0

    def _block(self, b: int) -> np.ndarray:
        blk = self._blocks.get(b)
        if blk is None:
            if b < self._next:
                raise ValueError(f"wander block {b} is gone (kept: {sorted(self._blocks)})")
            while self._next <= b:
                out = np.empty((self.BLOCK, 6))
                wander_block(self._s, self._phi, self._chol,
                             self._rng.standard_normal((self.BLOCK, 3, 2)), self.sigma, out)
                self._blocks[self._next] = out
                self._blocks.pop(self._next - 2, None)
                self._next += 1
            blk = self._blocks[b]
        return blk

    def offset(self, step: int) -> tuple:
        """(ox, oy, oz, vx, vy, vz) at physics step `step` (NWU)."""
        return tuple(self._block(step // self.BLOCK)[step % self.BLOCK].tolist())

    def estimate(self, x: tuple, step: int) -> tuple:
        """The 12-state as the estimator has it: position and velocity offset, attitude true."""
        o = self._block(step // self.BLOCK)[step % self.BLOCK]
        return (x[0] + o[0], x[1] + o[1], x[2] + o[2], x[3] + o[3], x[4] + o[4], x[5] + o[5]) + x[6:]
