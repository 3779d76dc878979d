"""`SimVehicle`: physics + inner loops + autopilot, stepped in 1 ms steps, with no network
and no clock.

Physics runs at 1 kHz; every 4th physics step (250 Hz) the autopilot's mode logic and
failsafes run and the inner loops compute a new command, held over the next four steps
(zero-order hold).
"""
from __future__ import annotations

import traceback

from .autopilot import SEV_CRITICAL, Autopilot, VehicleState
from .inner import InnerLoops
from .physics import Physics
from .vehicle_config import CONTROL_RATE_HZ, PHYSICS_RATE_HZ, SimConfig

STEPS_PER_TICK = int(PHYSICS_RATE_HZ / CONTROL_RATE_HZ)  # 4


class SimVehicle:
    """Physics + inner loops + autopilot, stepped in 1 ms steps. No sockets, no clock."""

    def __init__(self, cfg: SimConfig, unix_time_at_start_s: float = 0.0):
        self.cfg = cfg
        self.ap = Autopilot(cfg, unix_time_at_start_s)
        v = cfg.vehicle
        self.inner = InnerLoops(v.mass_kg, v.g_m_s2, v.kp_n_s2, v.cd_nm_s2, v.arm_m,
                                v.rotor_speed_max_rad_s, self.ap.gains)
        self._gains_version = self.ap.gains_version
        self.dt_s = 1.0 / PHYSICS_RATE_HZ
        self._new_physics()
        self.state = self._snapshot()
        self.handler_errors = 0
        self.last_error = ""

    def _new_physics(self) -> None:
        dist = self.cfg.disturbance() if self.cfg.disturbance_table is not None else None
        self.physics = Physics(self.cfg.vehicle, disturbance=dist, dt_s=self.dt_s)
        self.steps = 0

    @property
    def now(self) -> float:
        """Simulation time [s] from the step count (no accumulated rounding)."""
        return self.steps * self.dt_s

    def _snapshot(self) -> VehicleState:
        ph = self.physics
        return VehicleState(self.now, ph.x, ph.landed, ph.crash.reason if ph.crash else None,
                            ph.applied[0] / self.inner.thrust_max_n, self.inner.status)

    def handle(self, msg, link: str) -> None:
        try:
            self.ap.handle(msg, link, self.now, self.state)
        except Exception as e:  # a bug must not take the vehicle down: counted, said, kept
            self.handler_errors += 1
            self.last_error = f"{msg}\n{traceback.format_exc()}"
            self.ap.statustext(SEV_CRITICAL, f"Internal error on {msg.get_type()}: {e!r}"[:200])
        if self.ap.reboot_requested:
            self.ap.reboot()
            self.inner.reset()
            self._new_physics()
            self.state = self._snapshot()

    def advance(self, n_steps: int) -> None:
        ph = self.physics
        for _ in range(n_steps):
            if self.steps % STEPS_PER_TICK == 0:
                self._control()
            ph.step()
            self.steps += 1
        self.state = self._snapshot()

    def _control(self) -> None:
        ph = self.physics
        demand = self.ap.tick(self.now, self._snapshot())
        if self.ap.gains_version != self._gains_version:
            self.inner.set_gains(self.ap.gains)
            self._gains_version = self.ap.gains_version
        if demand is None:
            self.inner.reset()
            ph.set_command(0.0, 0.0, 0.0, 0.0)
            return
        thrust, m = self.inner.update(ph.x, demand, STEPS_PER_TICK * self.dt_s, ph.landed, ph.saturated)
        ph.set_command(thrust, m[0], m[1], m[2])

    def telemetry(self, force_link: str | None = None, force=()) -> None:
        self.ap.telemetry(self.now, self.state, force_link, force)

    def drain(self) -> list:
        return self.ap.drain()
