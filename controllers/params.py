"""What a controller believes about the vehicle (paper eq. 8 and docs/paper.md).

Kept separate from the simulator's own parameters: controllers and vehicles never import
each other, so a controller can be told wrong drag or mass while the vehicle flies the truth.
"""
from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class ModelParams:
    mass_kg: float = 0.486
    g_m_s2: float = 9.81
    arm_m: float = 0.25
    ixx_kg_m2: float = 3.8278e-3
    iyy_kg_m2: float = 3.8278e-3
    izz_kg_m2: float = 7.6566e-3
    jr_kg_m2: float = 2.8385e-5
    kp_n_s2: float = 2.9842e-5
    cd_nm_s2: float = 3.2320e-7
    kfx_n_s_m: float = 5.5670e-4
    kfy_n_s_m: float = 5.5670e-4
    kfz_n_s_m: float = 6.3540e-4
    kax_nm_s2: float = 5.5670e-4
    kay_nm_s2: float = 5.5670e-4
    kaz_nm_s2: float = 6.3540e-4
    rotor_speed_max_rad_s: float = 400.0
    tilt_max_rad: float = math.radians(35.0)
    # False: the autopilot allocates (rate or attitude setpoints) and its rotors are not these:
    # the rotor range neither cuts the yaw moment nor counts as saturation (which freezes the
    # adaptation); thrust and tilt still do.
    rotor_limits: bool = True

    @property
    def thrust_max_n(self) -> float:
        return 4.0 * self.kp_n_s2 * self.rotor_speed_max_rad_s ** 2

    @property
    def inertia(self) -> tuple[float, float, float]:
        return (self.ixx_kg_m2, self.iyy_kg_m2, self.izz_kg_m2)

    def drag_over_mass(self) -> tuple[float, float, float]:
        """Position rho targets kf_i / m [1/s]."""
        m = self.mass_kg
        return (self.kfx_n_s_m / m, self.kfy_n_s_m / m, self.kfz_n_s_m / m)

    def drag_over_inertia(self) -> tuple[float, float, float]:
        """Attitude rho targets ka_j / I_j [1/rad]."""
        return (self.kax_nm_s2 / self.ixx_kg_m2, self.kay_nm_s2 / self.iyy_kg_m2,
                self.kaz_nm_s2 / self.izz_kg_m2)
