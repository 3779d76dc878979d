"""The simulated vehicle's true physical parameters (docs/paper.md defaults; paper Table I source)."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class VehicleParams:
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
    # 400 rad/s gives thrust-to-weight ~ 4 (hover needs ~ 200 rad/s).
    rotor_speed_max_rad_s: float = 400.0
    # "abs": k q_dot |q_dot| (always opposes motion, SPEC departure 2); "print": k q_dot^2.
    angular_drag: str = "abs"
    # Touchdown faster than this, or more tilted, is a crash.
    crash_speed_m_s: float = 2.0
    crash_tilt_rad: float = 0.6
    # Beyond this tilt in flight the vehicle is considered lost (flipped).
    flip_tilt_rad: float = 1.4

    def __post_init__(self) -> None:
        if self.angular_drag not in ("abs", "print"):
            raise ValueError(f"angular_drag must be 'abs' or 'print', not {self.angular_drag!r}")
        for name in ("mass_kg", "g_m_s2", "arm_m", "ixx_kg_m2", "iyy_kg_m2", "izz_kg_m2",
                     "kp_n_s2", "cd_nm_s2", "rotor_speed_max_rad_s"):
            v = getattr(self, name)
            if not (v > 0.0 and v < float("inf")):
                raise ValueError(f"vehicle parameter {name} must be a positive finite number, not {v!r}")
        for name in ("jr_kg_m2", "kfx_n_s_m", "kfy_n_s_m", "kfz_n_s_m", "kax_nm_s2", "kay_nm_s2",
                     "kaz_nm_s2", "crash_speed_m_s", "crash_tilt_rad", "flip_tilt_rad"):
            v = getattr(self, name)
            if not (v >= 0.0 and v < float("inf")):  # a negative drag would feed energy in
                raise ValueError(f"vehicle parameter {name} must be a finite number >= 0, not {v!r}")

    @property
    def thrust_max_n(self) -> float:
        return 4.0 * self.kp_n_s2 * self.rotor_speed_max_rad_s ** 2

    @property
    def hover_rotor_speed_rad_s(self) -> float:
        return (self.mass_kg * self.g_m_s2 / (4.0 * self.kp_n_s2)) ** 0.5
