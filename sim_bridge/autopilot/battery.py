"""A 4S LiPo, linear in charge: current from the collective thrust while armed."""
from __future__ import annotations

from ..vehicle_config import Battery as BatterySettings


class Battery:
    def __init__(self, settings: BatterySettings):
        self.settings = settings
        self.reset()

    def reset(self) -> None:
        self.consumed_mah = 0.0
        self.amps = 0.0

    def update(self, dt_s: float, armed: bool, thrust_norm: float) -> None:
        b = self.settings
        amps = (b.idle_current_a + (b.full_thrust_current_a - b.idle_current_a) * thrust_norm
                if armed else 0.1)
        self.amps = amps
        self.consumed_mah += amps * dt_s / 3.6

    def remaining(self) -> float:
        return max(0.0, 1.0 - self.consumed_mah / self.settings.capacity_mah)

    def volts(self) -> float:
        b = self.settings
        return b.cells * (b.cell_empty_v + (b.cell_full_v - b.cell_empty_v) * self.remaining())
