"""Helpers for tests/test_identify*.py: seeded random bundled vehicles (another mass, drag,
rate-loop delay, motor lag and estimate wander than the companion is told), identification
on them, and flights judged on the simulator's truth. No tests here."""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

import controllers
from imperfect_vehicle import imperfect_config
from test_fly_support import fly_config, vehicle_process

from quadlink.base.gains import build_controller
from quadlink.companion.flyconfig import overlay, profile_model, profile_overlay
from quadlink.companion.identify import identify_config, law_for, run_identify
from quadlink.companion.offboard import fly
from quadlink.companion.predict import PredictConfig
from quadlink.offline.scenarios import load_vehicle

PAPER = load_vehicle()  # configs/vehicle.toml: what the companion is told by default
WANDER_TAU_S = 10.0  # the wander's time constant: slow, as a GPS-aided EKF's
D_TERM_S = 0.003  # sim.toml's roll/pitch rate D (MC_ROLLRATE_D), for the rate loop's own lag


@dataclass(frozen=True)
class RandomVehicle:
    seed: int
    mass_kg: float
    drag_x: float  # times the paper's
    delay_s: float
    motor_tau_s: float
    wander_m: float

    @property
    def vehicle(self) -> dict:
        f = self.drag_x
        return dict(mass_kg=self.mass_kg, kfx_n_s_m=PAPER.kfx_n_s_m * f, kfy_n_s_m=PAPER.kfy_n_s_m * f,
                    kfz_n_s_m=PAPER.kfz_n_s_m * f)

    @property
    def imperfections(self) -> dict:
        # the wander's time constant: slow, as a GPS-aided EKF's (and 0 m: none)
        return dict(rate_loop_delay_s=f"{self.delay_s:.3f}", motor_tau_s=f"{self.motor_tau_s:.3f}",
                    wander_m=f"{self.wander_m:.3f}", wander_z_m=f"{0.5 * self.wander_m:.3f}",
                    wander_tau_s=str(WANDER_TAU_S), wander_seed=str(self.seed))

    # the truth, from the vehicle's own parameters
    @property
    def hover_thrust(self) -> float:
        return self.mass_kg * PAPER.g_m_s2 / (4.0 * PAPER.kp_n_s2 * PAPER.rotor_speed_max_rad_s ** 2)

    def drag_per_s(self, axis: str) -> float:
        return getattr(PAPER, f"kf{axis}_n_s_m") * self.drag_x / self.mass_kg

    def drag_resolution_per_s(self, plan, axis: str) -> float:
        """The drag a fit from this flight's legs can resolve against this estimate's wander:
        the wander is a critically damped second-order Gauss-Markov offset (sigma, tau), whose
        velocity (in the estimate) is driven by white acceleration of intensity
        q = 4 sigma^2 / tau^3; averaged over the legs' T seconds at speed v it leaves
        sqrt(q / T) / v of drag (one standard error). Four of those (the wander's realisation
        depends on when the lockstep flight began, which the wall clock decides: at three, one
        check in a few hundred would fail by chance), and 0.002 1/s for the rest."""
        sigma = self.wander_m if axis != "z" else 0.5 * self.wander_m
        T = sum(w.t1_s - w.t0_s for w in plan.windows if w.what == f"leg_{axis}")
        v = plan.cfg.leg_speed_m_s if axis != "z" else plan.cfg.leg_z_speed_m_s
        q = 4.0 * sigma ** 2 / WANDER_TAU_S ** 3
        return 0.002 + 4.0 * math.sqrt(q / T) / v

    @property
    def rate_loop_own_tau_s(self) -> float:
        """The roll loop's own closed-loop time constant, (J + D S) / (P S) with S = kp l w_max^2
        the torque per unit (rate P 0.15, D on the measured acceleration)."""
        s = PAPER.kp_n_s2 * PAPER.arm_m * PAPER.rotor_speed_max_rad_s ** 2
        return (PAPER.ixx_kg_m2 + D_TERM_S * s) / (0.15 * s)


def random_vehicle(seed: int) -> RandomVehicle:
    """The issue's ranges: mass +-20 %, drag 1-1000 x the paper's (log-uniform), rate-loop
    delay 0-80 ms, motor lag 10-60 ms, estimate wander 0-0.2 m."""
    rng = np.random.default_rng(1000 + seed)
    return RandomVehicle(seed, round(PAPER.mass_kg * rng.uniform(0.8, 1.2), 4),
                         round(float(10 ** rng.uniform(0.0, 3.0)), 2), round(float(rng.uniform(0.0, 0.08)), 3),
                         round(float(rng.uniform(0.01, 0.06)), 3), round(float(rng.uniform(0.0, 0.2)), 3))


def identify_on(tmp_path: Path, v: RandomVehicle):
    """(IdentResult, the identification's log directory) on vehicle `v`."""
    cfg_file = imperfect_config(tmp_path, v.vehicle, **v.imperfections)
    with vehicle_process(None, lockstep=True, config=cfg_file) as (_, port):
        base = fly_config(port, tmp_path / "identify", controller="pid")
        law = build_controller("pid", base.model, path="identify")
        cfg, plan, guard = identify_config(base, law)
        res = run_identify(cfg, plan, guard)
    return res, plan


def fly_helix(tmp_path: Path, v: RandomVehicle, name: str, controller: str = "absmc-ext",
              duration_s: float = 20.0, gains: str | None = None, **options):
    """A law on the nominal helix on vehicle `v`, with these FlyConfig options (a ready law in
    `controller_obj`, else `controller` with `gains`; a section as a dict replaces what it names)."""
    cfg_file = imperfect_config(tmp_path, v.vehicle, **v.imperfections)
    with vehicle_process(None, lockstep=True, config=cfg_file) as (_, port):
        base = fly_config(port, tmp_path / name, controller=controller, duration_s=duration_s)
        model = options.pop("model", base.model)
        law = options.pop("controller_obj", None) or build_controller(controller, model, path=gains)
        sections = {k: options.pop(k) for k in list(options) if isinstance(options[k], dict)}
        fc = overlay(replace(base, model=model, controller_obj=law, **options), sections)
        return fly(fc)


def told_the_truth(v: RandomVehicle, model, law_gains=None, controller: str = "absmc-ext") -> dict:
    """The FlyConfig options of a flight told the true vehicle: its drag, its hover thrust
    and its rate loop (delay + the loop's own lag and the motors'); `law_gains`: the law's
    gains (the profile's, so that the two flights differ only in what they are told)."""
    m = replace(model, kfx_n_s_m=v.drag_per_s("x") * model.mass_kg, kfy_n_s_m=v.drag_per_s("y") * model.mass_kg,
                kfz_n_s_m=v.drag_per_s("z") * model.mass_kg)
    pc = replace(PredictConfig(), extra_s=v.delay_s, rate_tau_s=v.rate_loop_own_tau_s + v.motor_tau_s)
    out = dict(model=m, predict=pc, compensation=dict(hover_thrust=v.hover_thrust))
    if law_gains is not None:
        out["controller_obj"] = controllers.REGISTRY[controller][0](m, law_gains)
    return out


def with_profile(profile, model, controller: str = "absmc-ext") -> dict:
    """The FlyConfig options of `fly --profile`: its overlay, the model with its drag (and its
    rotor limits) and the law with its gains."""
    m = profile_model(profile, model)
    m = replace(m, rotor_limits=m.rotor_limits and profile.loop.rotor_limits)
    return dict(profile_overlay(profile), model=m, profile_autopilot=profile.provenance.autopilot,
                controller_obj=law_for(profile, controller, m))


def truth_track(tlog: Path) -> tuple[float, float]:
    """(airborne seconds, furthest horizontal-or-vertical distance from the take-off point [m])
    from the flight's HIL_STATE_QUATERNION (the vehicle's truth) in its tlog."""
    from pymavlink import mavutil
    from quadlink.base.frames import EARTH_RADIUS_M
    mlog = mavutil.mavlink_connection(str(tlog), dialect="common")
    rows = []
    while (m := mlog.recv_match(type="HIL_STATE_QUATERNION")) is not None:
        rows.append((m.time_usec * 1e-6, m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3))
    a = np.array(rows)
    lat0, lon0, alt0 = a[0, 1:]
    n = np.radians(a[:, 1] - lat0) * EARTH_RADIUS_M
    e = np.radians(a[:, 2] - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
    up = a[:, 3] - alt0
    air = up > 0.05
    airborne = float(a[air, 0].max() - a[air, 0].min()) if air.any() else 0.0
    # the distance from the start of the identification: the point above take-off at its height
    horiz = np.hypot(n, e)
    return airborne, float(np.max(horiz))
