"""What a flight reports: the live status line, and at the end the FlightResult with its
metrics (quadlink.base.metrics, as the offline simulation computes them) and the loop's own
figures (ticks, lateness, stale telemetry, held setpoints, lockstep resends, prediction)."""
from __future__ import annotations

import math
import time

from quadlink.companion.flightlog import EVENTS_NAME, METRICS_NAME, write_json
from quadlink.companion.flyconfig import FlightResult
from quadlink.companion.outcome import Outcome


STATUS_EVERY_S = 5.0  # flight time [s]: each such span of a flight gets a status call


def status(flight, now: float) -> None:
    """The live status for `FlyConfig.status`: at most four times a second of wall time, and at
    least once in every STATUS_EVERY_S of flight time."""
    if flight.cfg.status is None:
        return
    w = time.perf_counter()
    # At most four times a second of wall time, and once in every 5 s of flight time (a
    # lockstep flight runs many seconds in one: a log's progress lines count flight time).
    bucket = math.floor(now / STATUS_EVERY_S)
    if w - flight.last_status_wall < 0.25 and bucket == flight.last_status_bucket:
        return
    flight.last_status_wall, flight.last_status_bucket = w, bucket
    ms = flight.mission
    hb = ms.tel.heartbeat
    info = {"phase": ms.phase.value, "t_s": now,
            "tau_s": flight.ref.tau(now) if flight.ref is not None else None,
            "duration_s": flight.cfg.mission.duration_s,
            "err_m": flight.last_err,
            "alt_m": ms.tel.alt_m,
            "mode": ms.profile.mode_name(hb) if hb is not None else "?",
            "lockstep": flight.lockstep,
            "stale_ticks": flight.stale_ticks}
    if not flight.lockstep and flight.sched is not None:
        s = flight.sched
        recent = s.timing.recent
        info["late_p99_ms"] = 1e3 * sorted(recent)[int(0.99 * (len(recent) - 1))] if recent else None
        info["misses"] = s.misses
    elif flight.lockstep:
        wall = time.monotonic() - flight.mono0 - flight.lock_base
        info["realtime_factor"] = (now - flight.lock_base) / wall if wall > 0 else None
    flight.cfg.status(info)


def flight_result(flight) -> FlightResult:
    """The outcome, the metrics and the loop's figures; metrics.json and events.log written."""
    fin = flight.finished
    if flight.link is not None and flight.link.signing_rejected and (fin is None or fin.outcome is not Outcome.COMPLETED):
        flight.say(f"{flight.link.signing_rejected} incoming frames failed the signature check "
                   f"(wrong --signing-key, or the autopilot does not sign?)", "warn")
    outcome = fin.outcome if fin else Outcome.ABORTED
    reason = fin.reason if fin else "the mission did not finish"
    log = flight.csv.arrays() if len(flight.csv) else None
    loop = loop_stats(flight)
    metrics = flight_metrics(flight, log, outcome, reason, loop)
    if flight.logs_open:
        d = flight.cfg.log.path
        d.mkdir(parents=True, exist_ok=True)
        if metrics is not None:
            write_json(d / METRICS_NAME, metrics)
        with (d / EVENTS_NAME).open("w") as f:
            for t, level, text in flight.events:
                f.write(f"{t:10.3f} {level:<5} {text}\n")
    return FlightResult(outcome, reason, metrics, log, flight.cfg.log.path if flight.logs_open else None,
                        flight.lockstep, loop,
                        flight.events, flight.link.drops() if flight.link is not None else None,
                        autopilot_info(flight))


def loop_stats(flight) -> dict:
    if flight.sched is not None:
        st = flight.sched.stats()
    elif flight.wall_ticks is not None and flight.wall_ticks.n:
        iv = flight.wall_ticks
        jitter = iv.jitter_s
        st = {"ticks": iv.n, "period_ms": 1e3 / flight.cfg.mission.rate_hz, "deadline_misses": 0,
              "achieved_hz": None, "lateness_p50_ms": None, "lateness_p99_ms": None,
              "lateness_max_ms": None, "jitter_ms": None if jitter is None else 1e3 * jitter,
              "wall_steps_hz": iv.rate_hz}
    else:
        st = {"ticks": 0}
    st.update({"lockstep": flight.lockstep, "stale_ticks": flight.stale_ticks,
               "nonfinite_setpoints_held": flight.nonfinite_total,
               "lockstep_resends": flight.lockstep_resends,
               "rate_saturations": flight.encoder.rate_saturations if flight.encoder else 0,
               "telemetry_out_of_order": flight.out_of_order,
               "predict_horizon_p50_ms": (1e3 * flight.horizons.quantile(0.5) if flight.horizons else None),
               "predict_horizon_max_ms": 1e3 * flight.horizons.max if flight.horizons else None,
               "timesync_rtt_min_ms": (1e3 * flight.round_trip.fastest_s if flight.round_trip.count
                                       else None),
               "rate_hz": flight.cfg.mission.rate_hz,
               "hover_thrust": flight.encoder.thrust.hover_thrust if flight.encoder else None,
               "hover_thrust_autopilot": flight.hover.hover0 if flight.hover is not None else None,
               "track_integral_m": list(flight.trim.delta) if flight.trim is not None else None,
               "track_integral_held_ticks": flight.trim.held_ticks if flight.trim is not None else None})
    if flight.lockstep and flight.lock_base is not None:
        wall = time.monotonic() - flight.mono0 - flight.lock_base
        st["sim_s"] = flight.lock_steps / flight.cfg.mission.rate_hz
        st["realtime_factor"] = st["sim_s"] / wall if wall > 0 else None
    return st


def flight_metrics(flight, log, outcome: Outcome, reason: str, loop: dict) -> dict | None:
    from quadlink.base.metrics import compute_metrics, estimate_bounds
    import numpy as np
    cfg = flight.cfg
    if log is None or len(log["t"]) == 0:
        return None
    moments = np.column_stack([log["mx_nm"], log["my_nm"], log["mz_nm"]])
    met = compute_metrics(log["t"], log["err_m"], moments, log["thrust_n"],
                          steady_from_s=cfg.steady_from_s, crashed=False)
    sent = None
    if cfg.mission.setpoint != "torque":
        # Under rate or attitude setpoints the law's moments are its own numbers, never sent:
        # chattering and effort (of moments) are then null, and `sent` measures what was sent.
        met["law_chattering_nm_s"], met["law_effort_nm"] = met["chattering"], met["effort"]
        met["chattering"] = met["effort"] = None
        sent = sent_metrics(cfg.mission.setpoint, log, cfg.steady_from_s)
    d = flight.last_cmd.diag if flight.last_cmd is not None else None
    truth = {}  # unknown: a real vehicle's drag is what the estimates are for
    if cfg.scenario is not None:
        from quadlink.base.metrics import true_drag_targets
        truth = true_drag_targets(cfg.scenario)
    dt = 1.0 / cfg.mission.rate_hz
    from quadlink.companion.truth import truth_metrics
    truth_report = flight.truth.report()
    return {
        "controller": cfg.law.controller,
        "scenario": cfg.scenario.name if cfg.scenario is not None else cfg.trajectory_name,
        "switch": getattr(getattr(flight.ctrl, "gains", None), "switch", None),
        "duration_s": float(log["t"][-1] + dt),
        "steady_from_s": cfg.steady_from_s,
        **met,
        "sent": sent,
        "estimates": {"c1_hat": list(d.c1_hat) if d and d.c1_hat else None,
                      "rho": list(d.rho) if d and d.rho else None},
        "estimate_bounds": estimate_bounds(getattr(flight.ctrl, "gains", None)),
        "true_drag_over_inertia": truth,
        "bias_estimates": list(d.bias) if d and d.bias else None,
        "true_bias": cfg.scenario.bias_targets() if cfg.scenario is not None else None,
        "crash": None,
        # the simulator's ground truth: the same window measured where the vehicle really was
        **truth_metrics(log, cfg.steady_from_s, truth_report),
        "truth": truth_report,
        "wall_s": time.perf_counter() - flight.wall0,
        "flight": {"outcome": outcome.name.lower(), "exit_code": outcome.exit_code,
                   "reason": reason, "setpoint": cfg.mission.setpoint, "rate_hz": cfg.mission.rate_hz,
                   "url": cfg.link.url, "autopilot": autopilot_info(flight), "loop": loop,
                   "link": flight.link.drops() if flight.link is not None else None,
                   "params_restored": flight.params_restored,
                   **flight.monitor.report()},
    }


def sent_metrics(level: str, log: dict, steady_from_s: float) -> dict:
    """Chattering and effort of the setpoints as sent (held and limited ones included) over
    the steady window: body rates (FRD) [rad/s], or the attitude (NED Euler angles, from the
    quaternion sent) [rad]; and the normalized thrust T."""
    import numpy as np
    from quadlink.base import frames
    from quadlink.base.metrics import chatter_and_effort
    t = log["t"]
    if level == "position":  # the autopilot's own controller flew: nothing of ours to measure
        return {"setpoint": level}
    if level == "rates":
        sp = np.column_stack([log["sp_0"], log["sp_1"], log["sp_2"]])
        names = ("rate_chatter_rad_s2", "rate_effort_rad_s")
    else:
        quats = zip(log["sp_0"], log["sp_1"], log["sp_2"], log["sp_3"])
        sp = np.array([frames.quat_to_euler(q) for q in quats]).reshape(-1, 3)
        sp[:, 2] = np.unwrap(sp[:, 2])  # a heading across +-pi is no jump
        names = ("attitude_chatter_rad_s", "attitude_effort_rad")
    # a placeholder row before the first safe setpoint is NaN: it was never a setpoint
    ok = np.all(np.isfinite(sp), axis=1) & np.isfinite(log["sp_thrust"])
    t, sp, thrust = t[ok], sp[ok], log["sp_thrust"][ok]
    chatter, effort = chatter_and_effort(t, sp, steady_from_s=steady_from_s)
    thrust_chatter, thrust_rms = chatter_and_effort(t, thrust, steady_from_s=steady_from_s)
    return {"setpoint": level, names[0]: chatter, names[1]: effort,
            "thrust_chatter_1_s": thrust_chatter, "thrust_rms": thrust_rms}


def autopilot_info(flight) -> dict | None:
    """Who flew: the profile, the autopilot's version (AUTOPILOT_VERSION) and system id."""
    ms = flight.mission
    if ms is None:
        return None
    v = ms.tel.version
    return {"profile": ms.profile.name, "version": str(v) if v is not None else None,
            "system_id": ms.vehicle.sysid, "component_id": ms.vehicle.compid}
