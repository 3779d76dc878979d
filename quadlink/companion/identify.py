"""`quadlink identify`: one short identification mission through the `fly` loop, then the
fits (quadlink.ident.fits) and the profile they make (quadlink.ident.profile).

The mission is an ordinary flight (preflight, take-off, offboard at rate setpoints, hold,
land, disarm; Ctrl-C lands) whose reference is the identification plan and whose controller
is a law holding it with pulses on top (quadlink.companion.excite). Two fences bound it: the
flight's divergence guard at `track_fence_m` from the (moving) reference, and a guard at
`fence_m` from where offboard started; either, a failsafe or an estimate jump hands the
vehicle to hold and lands it, and nothing is fitted from a flight that did not complete.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from quadlink import __version__
from quadlink.companion.excite import AXES, ExciteConfig, Exciter, Guard, IdentPlan
from quadlink.companion.flyconfig import FlightResult, FlyConfig, overlay
from quadlink.companion.offboard import Flight
from quadlink.companion.outcome import Outcome
from quadlink.companion.setpoints import bundled_vehicle
from quadlink.ident import fits as F
from quadlink.ident import profile as P
from quadlink.ident.gains import scaled_gains

# Flown, landed and disarmed, but a fit was not trustworthy: no profile written (fly's 0-8
# and 130 mean what they mean there).
EXIT_REFUSED = 9
FENCE_M = 2.5  # from the start: the plan goes 0.8 m out, the law's error adds the rest
# from the reference: PX4 SIH's velocity estimate runs 0.2-0.3 m/s off its own position's rate
# for seconds at a time, which the hover law's velocity loop turns into 0.3-0.5 m of offset in
# the hover and up to 1 m on the legs (the first identification there stopped at 1.0 m, 60 s
# in); the plan's 0.8 m plus this stays inside FENCE_M, which bounds the mission.
TRACK_FENCE_M = 1.5
# The hover law is given the velocity's slow part from the position (quadlink.companion.velocity,
# 1 s): PX4 SIH's velocity estimate ran 0.35 m/s off its own position's rate for 10 s, and a
# velocity loop on it drifted the hover 1.2 m (the fence). The fits read the autopilot's own
# velocity (flight.csv vx_est...), not the blend.
IDENT_BLEND_S = 1.0
# A law damping on a velocity off by a steady dv settles dv / c0 from where its position says
# (c0 ~ 2 1/s at the shipped gains): above 10 mm/s, 5 mm or more, the velocity's slow part is
# taken from the position. ArduCopter 4.7 SITL's 24 mm/s (under the old 50 mm/s threshold)
# cost absmc-ext 20.6 mm of steady RMS against 8.0 mm with the blend.
VELOCITY_BLEND_M_S = 0.01


@dataclass
class IdentResult:
    flight: FlightResult
    profile: P.Profile | None = None
    refused: list[str] = field(default_factory=list)  # why no profile (each names its axis)
    fits: dict = field(default_factory=dict)
    max_distance_m: float = 0.0

    @property
    def exit_code(self) -> int:
        if self.flight.outcome is not Outcome.COMPLETED:
            return self.flight.exit_code
        return 0 if self.profile is not None else EXIT_REFUSED


def identify_config(base: FlyConfig, law, excite: ExciteConfig = ExciteConfig()) -> tuple[FlyConfig, IdentPlan, Guard]:
    """`base` (connection, model, logging) turned into the identification flight."""
    plan = IdentPlan(excite)
    guard = Guard(FENCE_M)
    m = base.model
    cfg = overlay(base, {"mission": dict(setpoint="rates", duration_s=plan.duration_s, max_error_m=TRACK_FENCE_M),
                         "compensation": dict(velocity_from_position_s=IDENT_BLEND_S, track_integral_per_s=0.0)})
    cfg = replace(cfg, trajectory=plan, trajectory_name="identification", steady_from_s=0.5 * plan.duration_s,
                  controller_obj=Exciter(law, plan, m.mass_kg * m.g_m_s2), guard=guard, read_rate_limits=True)
    return cfg, plan, guard


def run_identify(cfg: FlyConfig, plan: IdentPlan, guard: Guard) -> IdentResult:
    flight = Flight(cfg)
    res = flight.run()
    out = IdentResult(res, max_distance_m=guard.max_distance_m)
    if res.outcome is not Outcome.COMPLETED or res.log is None:
        out.refused.append(f"the mission did not complete ({res.outcome.name.lower()}: {res.reason}): nothing fitted")
        return out
    ms = flight.mission
    try:
        out.fits = fit_all(res.log, plan, cfg.model.g_m_s2, res.loop, rate_accel_limits(ms))
    except F.FitRefused as e:
        out.refused.append(str(e))
        return out
    out.refused = out.fits.pop("refused")
    if out.refused:
        return out
    limits = rate_limits(ms)
    out.profile = make_profile(out.fits, limits, ms, res, cfg, plan, guard)
    return out


def fit_all(log: dict, plan: IdentPlan, g: float, loop: dict, accel: dict | None = None) -> dict:
    """Every fit from the flight's log; refusals collected under "refused" (each names its
    quantity) so that one bad axis does not hide another. `accel`: axis -> the autopilot's
    input-shaping acceleration limit [rad/s^2] (rate_accel_limits; absent or 0: none)."""
    # A real-time loop that ticks before new telemetry has come logs the same sample again (the
    # same attitude stamp; 12 % of the rows against PX4 SIH at 100 Hz): it carries no new
    # measurement, and its zero time step made every derivative after it NaN. The first of each.
    stamps = np.asarray(log["t_vehicle_s"], dtype=float)
    new = np.concatenate(([True], np.diff(stamps) > 0))
    if not new.all():
        log = {k: np.asarray(v)[new] for k, v in log.items()}
    t = np.asarray(log["t"], dtype=float)
    tv = np.asarray(log["t_vehicle_s"], dtype=float)
    col = lambda *names: np.column_stack([np.asarray(log[n], dtype=float) for n in names])  # noqa: E731
    euler, erate = col("phi", "theta", "psi"), col("phi_dot", "theta_dot", "psi_dot")
    pos = col("x", "y", "z")
    # the autopilot's own velocity (vx is the blend the hover law was given)
    vel = col("vx_est", "vy_est", "vz_est") if "vx_est" in log else col("vx", "vy", "vz")
    w = F.body_rates(euler, erate)
    sp = col("sp_0", "sp_1", "sp_2") * np.array((1.0, -1.0, -1.0))  # FRD -> FLU
    out: dict = {"refused": []}
    for i, axis in enumerate(AXES):
        try:
            out[axis] = F.fit_lag(tv, sp[:, i], w[:, i], axis, eval_mask=plan.mask(t, axis),
                                  accel_max=(accel or {}).get(axis, 0.0))
        except F.FitRefused as e:
            out["refused"].append(str(e))
    thrust = np.asarray(log["sp_thrust"], dtype=float)
    acc = np.column_stack([F.derivative(tv, vel[:, i]) for i in range(3)])
    # the thrust pulses and the hover after them (the hover thrust is their intercept)
    t_pulse = t[plan.mask(t, "thrust")].min()
    hover = plan.mask(t, "thrust") | (plan.mask(t, "hover") & (t > t_pulse))
    kz = 0.0
    for _ in range(2):  # the thrust pulses climb: their drag is taken out, then the drag refitted
        az = acc[:, 2] + kz * vel[:, 2]
        th = F.fit_thrust(tv, thrust, euler, _integral(tv, az), g, eval_mask=hover)
        # the push per unit thrust as the hover defines it (g / hover: what holds the weight
        # gives g), with the thrust's fitted timing
        lagged = F.response(tv, thrust, replace(th.lag, gain=1.0), with_offset=False)
        a_push = (g / th.hover_thrust) * lagged[:, None] * F.thrust_axis(euler)
        a_push[:, 2] -= g
        drag = {}
        for i, ax in enumerate("xyz"):
            m = plan.mask(t, f"leg_{ax}") | plan.mask(t, "hover")
            try:
                drag[ax] = F.fit_drag(vel[m, i], a_push[m, i], acc[m, i], ax)
            except F.FitRefused as e:
                drag[ax] = e
        kz = drag["z"].per_s if isinstance(drag["z"], F.DragFit) else 0.0
    out["thrust"] = th
    for ax, d in drag.items():
        if isinstance(d, F.FitRefused):
            out["refused"].append(str(d))
    out["drag"] = drag
    truth = col("truth_x", "truth_y", "truth_z")
    out["estimate"] = F.fit_estimate(tv, pos, vel, truth if np.all(np.isfinite(truth)) else None)
    # the link's part of the dead time, which the latency compensation already predicts over
    p50 = loop.get("predict_horizon_p50_ms")
    out["link_s"] = 0.0 if p50 is None else 1e-3 * p50
    return out


def _integral(t_s, a):
    """A velocity whose derivative is `a` (fit_thrust differentiates what it is given)."""
    v = np.zeros(len(a))
    v[1:] = np.cumsum(0.5 * (a[1:] + a[:-1]) * np.diff(t_s))
    return v


def rate_limits(ms) -> dict:
    """axis -> (limit rad/s or 0, source): the autopilot's own parameters, never assumed."""
    out = {}
    served = ms.param("QL_SP_RATE_MAX")
    for axis, name in zip(AXES, ms.profile.rate_limit_params):
        v = ms.param(name)
        if v is not None and math.isfinite(v) and v > 0:  # deg/s in both (ArduCopter 0: none)
            out[axis] = (math.radians(v), name)
        elif served is not None and served > 0:
            out[axis] = (float(served), "QL_SP_RATE_MAX")
        elif v is not None and v == 0:
            out[axis] = (0.0, f"{name} 0 (no limit)")
        else:
            out[axis] = (0.0, f"{name} not served")
    return out


def rate_accel_limits(ms) -> dict:
    """axis -> the acceleration [rad/s^2] at which the autopilot slews a rate setpoint before
    its rate loop (ArduCopter's ATC_ACCEL_R/P/Y_MAX, centi-deg/s^2, when ATC_RATE_FF_ENAB is
    on); an axis without one is absent. Against ArduCopter 4.7 SITL a pulse pair's flip of
    1.2 rad/s takes 62 ms of roll slewing (0.8 rad/s of yaw: 170 ms): fitted as a plain delayed
    lag it read as 27 + 31 ms of roll loop and refused yaw (R^2 0.83)."""
    pr = ms.profile
    switch = ms.param(pr.rate_shaping_switch) if pr.rate_shaping_switch else None
    if switch is not None and switch < 0.5:
        return {}
    out = {}
    for axis, name in zip(AXES, pr.rate_accel_params):
        v = ms.param(name)
        if v is not None and math.isfinite(v) and v > 0:
            out[axis] = math.radians(v / 100.0)
    return out


def loop_choices(fits: dict, bundled: bool, limits: dict) -> P.Loop:
    """The `fly` options that follow from the fits (docs/identify.md)."""
    r, p = fits["roll"], fits["pitch"]
    est: F.EstimateFit = fits["estimate"]
    drag = fits["drag"]
    delay = max(0.0, 0.5 * (r.delay_s + p.delay_s) - fits["link_s"])
    lims = [v for v, _ in limits.values() if v > 0]
    steady_push = max(abs(drag["x"].bias_m_s2), abs(drag["y"].bias_m_s2))
    return P.Loop(rate_loop_delay_s=round(delay, 4), rate_loop_tau_s=round(0.5 * (r.lag_s + p.lag_s), 4),
                  position_delay_s=round(max(0.0, -est.velocity_lag_s), 4),
                  # a velocity that disagrees slowly with its position: take the slow part from it
                  velocity_from_position_s=1.0 if est.velocity_slow_m_s > VELOCITY_BLEND_M_S else 0.0,
                  # a steady push the laws have no term for: an integral loop around them
                  track_integral_per_s=0.5 if steady_push > 0.05 else 0.0,
                  hover_thrust=round(fits["thrust"].hover_thrust, 5),
                  rotor_limits=bundled, rate_limit_rad_s=min(lims) if lims else 0.0)


def make_profile(fits, limits, ms, res, cfg, plan, guard) -> P.Profile:
    bundled = bundled_vehicle(ms)
    ap = res.autopilot or {}

    def axis(name):
        f: F.LagFit = fits[name]
        lim, src = limits[name]
        return P.Axis(f.delay_s, f.tau_s, f.tau2_s, f.gain, lim, src, f.quality.r2, f.quality.nrmse, f.quality.samples)
    th: F.ThrustFit = fits["thrust"]
    d = fits["drag"]
    est: F.EstimateFit = fits["estimate"]
    return P.Profile(
        provenance=P.Provenance(autopilot=ms.profile.name, version=ap.get("version") or "", bundled=bundled,
                                date=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), quadlink=__version__,
                                controller=cfg.law.controller, offboard_s=round(plan.duration_s, 2),
                                max_distance_m=round(guard.max_distance_m, 3)),
        hover=P.Hover(th.hover_thrust, th.accel_gain_m_s2, th.lag.delay_s, th.lag.lag_s, th.lag.quality.r2,
                      th.lag.quality.nrmse, th.lag.quality.samples),
        roll=axis("roll"), pitch=axis("pitch"), yaw=axis("yaw"),
        drag=P.Drag(d["x"].per_s, d["y"].per_s, d["z"].per_s, d["x"].bias_m_s2, d["y"].bias_m_s2,
                    d["z"].bias_m_s2, max(d[a].speed_m_s for a in "xyz"), d["x"].quality.r2,
                    d["y"].quality.r2, d["z"].quality.r2, sum(d[a].quality.samples for a in "xyz")),
        estimate=P.Estimate(est.velocity_lag_s, est.velocity_rms_m_s, est.velocity_slow_m_s, est.wander_rms_m,
                            *est.wander_bands_m, est.source, est.samples),
        loop=loop_choices(fits, bundled, limits),
        gains={law: {k: tuple(v) for k, v in t.items()} for law, t in scaled_gains(rate_mean_delay_s(fits)).items()})


def rate_mean_delay_s(fits: dict) -> float:
    """Roll and pitch's mean delay (dead time + lags): what the gains are scaled by."""
    return 0.5 * sum(fits[a].delay_s + fits[a].lag_s for a in ("roll", "pitch"))


def law_for(prof: P.Profile, name: str, model, switch: str | None = None):
    """Controller `name` with the profile's gains for it (`fly --profile` without --gains)."""
    import controllers
    cls, _ = controllers.REGISTRY[name]
    return cls(model, prof.law_gains(name, switch))
