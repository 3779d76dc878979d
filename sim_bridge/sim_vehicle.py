"""`SimVehicle`: physics + inner loops + autopilot, stepped in 1 ms steps, with no network
and no clock.

Physics runs at 1 kHz; every 4th physics step (250 Hz) the autopilot's mode logic and
failsafes run and the inner loops compute a new command, held over the next four steps
(zero-order hold).

sim.toml [imperfections] (sim_bridge.imperfections): a motor lag replaces `Physics` by
`LaggedPhysics`; a wandering estimate is what the autopilot and its loops see (`_snapshot`,
`_control`); a telemetry latency keeps the last steps' states so that telemetry describes
the one that long ago (`_sample`). With none of them the paths below are those of the ideal vehicle.
"""
from __future__ import annotations

import traceback
from collections import deque

from .autopilot import SEV_CRITICAL, Autopilot, VehicleState
from .imperfections import LaggedPhysics, Wander, steps_of
from .inner import InnerLoops
from .physics import Physics
from .vehicle_config import CONTROL_RATE_HZ, PHYSICS_RATE_HZ, SimConfig

STEPS_PER_TICK = int(PHYSICS_RATE_HZ / CONTROL_RATE_HZ)  # 4


class SimVehicle:
    """Physics + inner loops + autopilot, stepped in 1 ms steps. No sockets, no clock.

    A reboot (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, disarmed) and a brown-out (`brownout()`, or
    sim.toml [reboot] brownout_at_s: the autopilot restarts in flight) leave the vehicle
    silent for [reboot] outage_s: no telemetry, input ignored, motors off, physics running.
    Then the autopilot boots with its clock (time_boot_ms) from zero. A reboot also puts the
    vehicle back at home at rest (clearing a crash); a brown-out leaves it where it is
    (falling, if it was flying)."""

    def __init__(self, cfg: SimConfig, unix_time_at_start_s: float = 0.0):
        self.cfg = cfg
        self.ap = Autopilot(cfg, unix_time_at_start_s)
        v = cfg.vehicle
        # the loops' hover thrust is the mass's share of F_max: the one the autopilot believes
        believed_mass_kg = v.mass_kg * (1.0 + cfg.imperfections.hover_param_error)
        self.inner = InnerLoops(believed_mass_kg, v.g_m_s2, v.kp_n_s2, v.cd_nm_s2, v.arm_m,
                                v.rotor_speed_max_rad_s, self.ap.gains)
        self._gains_version = self.ap.gains_version
        self.dt_s = 1.0 / PHYSICS_RATE_HZ
        self._latency_steps = steps_of(cfg.imperfections.telemetry_latency_s, self.dt_s)
        self._new_physics()
        self._down_until: int | None = None   # physics step at which the autopilot boots again
        self._down_kind = ""                  # "reboot" or "brownout"
        b = cfg.reboot.brownout_at_s
        self._brownout_step = int(round(b / self.dt_s)) if b > 0.0 else None
        self.boots = 0                        # restarts since power-on
        self.ignored_while_down = 0
        self.state = self._snapshot()
        self.handler_errors = 0
        self.last_error = ""

    def _new_physics(self) -> None:
        dist = self.cfg.disturbance() if self.cfg.disturbance_table is not None else None
        imp = self.cfg.imperfections
        kw = dict(disturbance=dist, dt_s=self.dt_s, wind=self.cfg.wind())
        if imp.motor_tau_s > 0.0:
            self.physics = LaggedPhysics(self.cfg.vehicle, imp.motor_tau_s, **kw)
        else:
            self.physics = Physics(self.cfg.vehicle, **kw)
        self.wander = Wander(imp, self.dt_s) if imp.wanders else None  # the same from every boot
        self.steps = 0
        self._boot_step = 0
        self._new_history()

    def _new_history(self) -> None:
        """The true states of the last telemetry_latency_s, oldest first (None: no latency)."""
        n = self._latency_steps
        self._history = deque([self.physics.x], maxlen=n + 1) if n > 0 else None

    @property
    def now(self) -> float:
        """The autopilot's time since boot [s], from the step count (no accumulated rounding)."""
        return (self.steps - self._boot_step) * self.dt_s

    @property
    def down(self) -> bool:
        """Rebooting: silent, deaf, motors off."""
        return self._down_until is not None

    def _snapshot(self, x=None) -> VehicleState:
        """What the autopilot knows now: the estimate `x` (default: of the physics' state)."""
        ph = self.physics
        if x is None:
            x = ph.x if self.wander is None else self.wander.estimate(ph.x, self.steps)
        return VehicleState(self.now, x, ph.landed, ph.crash.reason if ph.crash else None,
                            ph.applied[0] / self.inner.thrust_max_n, self.inner.status)

    def _sample(self) -> VehicleState | None:
        """The estimate telemetry_latency_s ago (or since boot, if less), stamped with its own
        time; landed, crash, thrust and loop status stay current. None: no latency."""
        h = self._history
        if h is None:
            return None
        step = self.steps - (len(h) - 1)
        x = h[0] if self.wander is None else self.wander.estimate(h[0], step)
        s = self.state
        return VehicleState((step - self._boot_step) * self.dt_s, x, s.landed, s.crash_reason,
                            s.thrust_norm, s.inner_status)

    def handle(self, msg, link: str) -> None:
        if self._down_until is not None:
            self.ignored_while_down += 1
            return
        try:
            self.ap.handle(msg, link, self.now, self.state)
        except Exception as e:  # a bug must not take the vehicle down: counted, said, kept
            self.handler_errors += 1
            self.last_error = f"{msg}\n{traceback.format_exc()}"
            self.ap.statustext(SEV_CRITICAL, f"Internal error on {msg.get_type()}: {e!r}"[:200])
        if self.ap.reboot_requested:
            self._go_down("reboot")

    def brownout(self) -> None:
        """The autopilot loses power in flight (a test hook): motors off, silent for
        [reboot] outage_s, then it boots where the vehicle is, clock from zero."""
        if self._down_until is None:
            self._go_down("brownout")

    def _go_down(self, kind: str) -> None:
        self._down_kind = kind
        self._down_until = self.steps + int(round(self.cfg.reboot.outage_s / self.dt_s))
        self.inner.reset()
        self.physics.set_command(0.0, 0.0, 0.0, 0.0)
        if self._down_until <= self.steps:
            self._boot()

    def _boot(self) -> None:
        self._down_until = None
        self.boots += 1
        self.ap.reboot()
        self.inner.reset()
        if self._down_kind == "reboot":
            self._new_physics()
        else:
            self._boot_step = self.steps
            self._new_history()  # no telemetry from before the restart
        self.state = self._snapshot()

    def advance(self, n_steps: int) -> None:
        if self._down_until is not None or self._brownout_step is not None or self._history is not None:
            self._advance_with_events(n_steps)
            return
        ph = self.physics
        for _ in range(n_steps):
            if self.steps % STEPS_PER_TICK == 0:
                self._control()
            ph.step()
            self.steps += 1
        self.state = self._snapshot()

    def _advance_with_events(self, n_steps: int) -> None:
        """`advance` while a reboot or a brown-out is pending, or with a telemetry latency
        (each step's state kept): the common path stays lean."""
        for _ in range(n_steps):
            if self._brownout_step is not None and self.steps >= self._brownout_step:
                self._brownout_step = None
                self.brownout()
            if self._down_until is not None and self.steps >= self._down_until:
                self._boot()
            if self._down_until is None and self.steps % STEPS_PER_TICK == 0:
                self._control()
            self.physics.step()
            self.steps += 1
            if self._history is not None:
                self._history.append(self.physics.x)
        self.state = self._snapshot()

    def _control(self) -> None:
        ph = self.physics
        x = ph.x if self.wander is None else self.wander.estimate(ph.x, self.steps)
        demand = self.ap.tick(self.now, self._snapshot(x))
        if self.ap.gains_version != self._gains_version:
            self.inner.set_gains(self.ap.gains)
            self._gains_version = self.ap.gains_version
        if demand is None:
            self.inner.reset()
            ph.set_command(0.0, 0.0, 0.0, 0.0)
            return
        thrust, m = self.inner.update(x, demand, STEPS_PER_TICK * self.dt_s, ph.landed, ph.saturated)
        ph.set_command(thrust, m[0], m[1], m[2])

    def telemetry(self, force_link: str | None = None, force=()) -> None:
        if self._down_until is None:
            self.ap.telemetry(self.now, self.state, force_link, force, self._sample(), self.physics.x)

    def drain(self) -> list:
        return self.ap.drain()
