"""Faults on the link (quadlink.mavlink.relay) and controller integrity (issue 5, points 2 and 5).

Loss and delay are flown in real time: in lockstep a lost setpoint is a lost simulation step
and a delay costs no simulated time, so neither would mean what it means on a real link.
Outages are real time too, because both failsafes (the vehicle's COM_OF_LOSS_T and the
companion's telemetry-loss timeout) run on the wall clock.

Figures (printed with -s) go to docs/reliability.md.
"""
from __future__ import annotations

import dataclasses
import math
import socket
import threading
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink2

import controllers
from quadlink.companion.mission import Outcome
from quadlink.companion.offboard import fly
from quadlink.mavlink.relay import FaultSpec, Relay, RelayConfig

from test_fly_support import (assert_estimates_in_bounds, fly_config, sim_config_file, vehicle_process,
                              vehicle_thread, wait_for)

SCENARIO = "disturbed_unknown_drag"
PX4_OFFBOARD = 6 << 16


# At 20 % loss each way a command's round trip fails 36 % of the time, so the default five
# attempts leave 0.36^5 = 0.6 % per command unanswered: with the eight or so commands and the
# parameter reads of a flight, about one lossy flight in twenty aborted (safely, on the
# ground) before it flew. These flights test the loop under loss, so they ask as often as such
# a link needs (0.36^10 = 4e-5 a command).
LOSSY_LINK_ATTEMPTS = {"command_attempts": 10, "param_attempts": 8}


def relayed_flight(tmp_path, name, faults: FaultSpec | None, *, duration_s=12.0, seed=5, config=None,
                   **fly_kw):
    if faults is not None and faults.loss > 0:
        fly_kw["mission"] = {**LOSSY_LINK_ATTEMPTS, **fly_kw.get("mission", {})}
    with vehicle_process(SCENARIO, lockstep=False, config=config) as (proc, port):
        cfg_relay = RelayConfig.symmetric(("127.0.0.1", 0), ("127.0.0.1", port),
                                          faults or FaultSpec(), seed=seed)
        with Relay(cfg_relay) as relay:
            cfg = fly_config(relay.listen_address[1], tmp_path / name, scenario=SCENARIO,
                             duration_s=duration_s, **{**fly_kw, "mission": dict(fly_kw.get("mission", {}), want_lockstep=False)})
            res = fly(cfg)
            stats = relay.stats()
    return res, cfg, stats


_CLEAN = {}


def clean_flight(tmp_path):
    if "res" not in _CLEAN:
        _CLEAN["res"], _CLEAN["cfg"], _ = relayed_flight(tmp_path, "clean", None)
    return _CLEAN["res"], _CLEAN["cfg"]


@pytest.mark.soak
def test_lossy_link_still_tracks(tmp_path):
    clean, cfg0 = clean_flight(tmp_path)
    lossy, cfg1, stats = relayed_flight(tmp_path, "lossy", FaultSpec(loss=0.2))
    assert clean.outcome is Outcome.COMPLETED, clean.reason
    assert lossy.outcome is Outcome.COMPLETED, lossy.reason
    r0, r1 = clean.metrics["steady_rms_error_m"], lossy.metrics["steady_rms_error_m"]
    print(f"\nreal time, {SCENARIO}, absmc-ext rates 100 Hz, 12 s (steady t >= 6 s): "
          f"clean {1e3 * r0:.1f} mm, 20 % loss both ways {1e3 * r1:.1f} mm; relay "
          f"to_vehicle dropped {stats.to_vehicle.dropped}/{stats.to_vehicle.received}, "
          f"to_companion dropped {stats.to_companion.dropped}/{stats.to_companion.received}")
    assert 0.15 < stats.to_vehicle.dropped / stats.to_vehicle.received < 0.25
    assert r1 < 0.1 and r1 < 2.5 * r0 + 0.01, (r0, r1)
    for res, cfg in ((clean, cfg0), (lossy, cfg1)):
        assert_estimates_in_bounds(res, cfg.controller_obj)


@pytest.mark.soak
def test_lossy_delayed_link_still_tracks(tmp_path):
    """The requirement: 20 % loss and 20 ms +- 10 ms each way, absmc-ext still tracks. Without
    latency compensation (FlyConfig.predict.enabled = False) this flight oscillates at ~2.3 Hz
    and diverges (docs/reliability.md); with it, it completes within 2x clean + 10 mm."""
    clean, _ = clean_flight(tmp_path)
    res, cfg, stats = relayed_flight(tmp_path, "delayed", FaultSpec(loss=0.2, delay_ms=20.0, jitter_ms=10.0))
    loop = res.loop
    r0 = clean.metrics["steady_rms_error_m"]
    print(f"\n20 % loss + 20 +- 10 ms: {res.outcome.name} ({res.reason[:160]}); steady RMS "
          f"{res.metrics and 1e3 * res.metrics['steady_rms_error_m']} mm vs clean {1e3 * r0:.1f} mm; "
          f"prediction horizon p50 {loop.get('predict_horizon_p50_ms')} ms (TIMESYNC fastest round "
          f"trip {loop.get('timesync_rtt_min_ms')} ms), rate setpoints limited "
          f"{loop.get('rate_saturations')}, out-of-order telemetry {loop.get('telemetry_out_of_order')}; "
          f"relay to_vehicle dropped {stats.to_vehicle.dropped}/{stats.to_vehicle.received}")
    assert res.outcome is Outcome.COMPLETED, res.reason
    assert 0.15 < stats.to_vehicle.dropped / stats.to_vehicle.received < 0.25
    r1 = res.metrics["steady_rms_error_m"]
    assert r1 < 0.1 and r1 < 2.0 * r0 + 0.01, (r0, r1)
    # the compensation was at work: ~20 ms each way plus the telemetry's own age
    assert 0.025 < loop["predict_horizon_p50_ms"] / 1e3 < 0.09, loop["predict_horizon_p50_ms"]
    assert loop["telemetry_out_of_order"] > 0   # the jitter reorders; those samples are not used
    assert_estimates_in_bounds(res, cfg.controller_obj)


@pytest.mark.slow
def test_a_short_lossy_delayed_flight_completes_with_latency_compensation(tmp_path):
    """The default run's check of docs/reliability.md's claim "20 % loss + 20 ms +- 10 ms delay
    each way: completed, with latency compensation" (the soak above flies it for 12 s). A 6 s
    trajectory; a low take-off (0.5 m) and a faster landing (the vehicle's MPC_LAND_SPEED) keep
    it near 15 s of wall time. Measured over eighteen runs (fault seeds 1-5, take-off 0.5-1.5 m,
    five beside other flights at a load average of ~5): steady RMS (t >= 3 s) 63-98 mm, steady
    max 82-110 mm, prediction horizon p50 47-58 ms, 21-22 % of each direction dropped. Without
    the compensation this flight oscillates and flips (1.9 m). Bounds: 1.5x the worst.

    The take-off altitude is the companion's (MIS_TAKEOFF_ALT written and confirmed before
    arming), not the vehicle's own 2.5 m: the trajectory starts within 0.2 m of 0.5 m (fault
    seeds 1-6: 0.41-0.49 m, where the take-off handed over at 0.9 of it and the lossy
    priming sagged). Before that write was confirmed, fault seeds 2, 4 and 6 lost it and
    started at 2.42-2.46 m; this test flies seed 2."""
    conf = sim_config_file(tmp_path, land_speed_m_s=1.2)
    res, cfg, stats = relayed_flight(tmp_path, "short", FaultSpec(loss=0.2, delay_ms=20.0, jitter_ms=10.0),
                                     duration_s=6.0, config=conf, mission=dict(takeoff_alt_m=0.5), seed=2)
    # (the last events say where a failure came from: one in about thirty runs has not landed
    # within 60 s, hovering at 1.1 m, cause not yet found)
    assert res.outcome is Outcome.COMPLETED, (res.reason, res.events[-25:])
    assert abs(res.log["z"][0] - 0.5) < 0.2, res.log["z"][0]  # (the vehicle's origin is on the ground)
    assert any(text.startswith("MIS_TAKEOFF_ALT set to 0.5 and confirmed") for _, _, text in res.events)
    for d in (stats.to_vehicle, stats.to_companion):
        assert 0.15 < d.dropped / d.received < 0.25, (d.dropped, d.received)
    m, loop = res.metrics, res.loop
    print(f"\nshort lossy delayed flight: steady RMS {1e3 * m['steady_rms_error_m']:.1f} mm, max "
          f"{1e3 * m['steady_max_error_m']:.1f} mm, horizon p50 {loop['predict_horizon_p50_ms']:.1f} ms")
    assert m["steady_rms_error_m"] < 0.15 and m["steady_max_error_m"] < 0.165, m
    assert 30.0 < loop["predict_horizon_p50_ms"] < 87.0, loop["predict_horizon_p50_ms"]
    assert loop["telemetry_out_of_order"] > 0   # the jitter reorders; those samples are not used
    assert_estimates_in_bounds(res, cfg.controller_obj)


class ShiftedClock:
    """A monotonic clock the test can jump forward, to open a relay outage window at the
    moment the flight is tracking (the windows count from the relay's start)."""

    def __init__(self):
        self.shift = 0.0

    def __call__(self):
        return time.monotonic() + self.shift


OUTAGE_AT = 1000.0


def flight_with_outage(tmp_path, server, outage_s, **kw):
    clock = ShiftedClock()
    faults = FaultSpec(outages_s=((OUTAGE_AT, OUTAGE_AT + outage_s),))
    relay = Relay(RelayConfig.symmetric(("127.0.0.1", 0), ("127.0.0.1", server.ports["api"]), faults, seed=1),
                  clock=clock)
    opened = {}

    def notice(text, level):
        if text.startswith("offboard: flying") and not opened:
            def later():
                time.sleep(1.0)
                clock.shift = OUTAGE_AT - (time.monotonic() - relay._t0) + 1e-3
                opened["t"] = time.monotonic()
            threading.Thread(target=later, daemon=True).start()

    relay.start()
    try:
        cfg = fly_config(relay.listen_address[1], tmp_path, duration_s=kw.pop("duration_s", 4.0), notice=notice,
                         mission=dict(want_lockstep=False), **kw)
        res = fly(cfg)
    finally:
        stats = relay.stop()
    if res.log is not None:
        assert_estimates_in_bounds(res, cfg.controller_obj)
    return res, stats, opened


@pytest.mark.slow
def test_short_outage_is_ridden_through(tmp_path):
    with vehicle_thread("nominal", lockstep=False) as server:
        res, stats, opened = flight_with_outage(tmp_path, server, 0.6)
        ap = server.vehicle.ap
        assert not ap.failsafe
    assert "t" in opened
    assert stats.to_vehicle.dropped_outage > 20 and stats.to_companion.dropped_outage > 20
    assert res.outcome is Outcome.COMPLETED, res.reason
    print(f"\n0.6 s outage (COM_OF_LOSS_T 1 s): completed, steady RMS "
          f"{1e3 * res.metrics['steady_rms_error_m']:.1f} mm, dropped {stats.to_vehicle.dropped_outage} "
          f"setpoints / {stats.to_companion.dropped_outage} telemetry")


@pytest.mark.soak
def test_long_outage_holds_then_lands_and_needs_an_explicit_offboard_entry(tmp_path):
    conf = sim_config_file(tmp_path, offboard_loss_land_delay_s=3.0)  # QL_OF_LAND_T
    with vehicle_thread("nominal", lockstep=False, config=conf) as server:
        ap = server.vehicle.ap
        res, stats, opened = flight_with_outage(tmp_path / "log", server, 2.5, duration_s=10.0)
        t_abort = time.monotonic()
        # the companion gave up (exit 4); the vehicle's own failsafe has it: Hold
        assert res.outcome is Outcome.LINK_LOST and res.exit_code == 4, res.reason
        wait_for(lambda: ap.failsafe and ap.mode.value == "AUTO.LOITER", 2.0, "the offboard-loss Hold")
        assert ap.armed and not server.vehicle.state.landed
        # the link is back (the outage has ended): setpoints alone must not re-enter offboard
        wait_for(lambda: time.monotonic() - opened["t"] > 2.6, 5.0, "the end of the outage")
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        codec = mavlink2.MAVLink(None, srcSystem=245, srcComponent=191)
        dest = ("127.0.0.1", server.ports["api"])
        sp = mavlink2.MAVLink_set_attitude_target_message(0, 1, 1, 128, [1, 0, 0, 0], 0, 0, 0,
                                                          ap.params["MPC_THR_HOVER"])
        t_end = time.monotonic() + 1.0
        while time.monotonic() < t_end:
            s.sendto(sp.pack(codec), dest)
            time.sleep(0.02)
        assert ap.mode.value == "AUTO.LOITER", ap.mode
        # an explicit DO_SET_MODE OFFBOARD with the stream fresh does take control again
        s.sendto(mavlink2.MAVLink_command_long_message(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0).pack(codec), dest)
        s.sendto(sp.pack(codec), dest)
        wait_for(lambda: ap.mode.value == "OFFBOARD", 1.0, "offboard on explicit request")
        # hand it back and let the failsafe chain be seen to the end: Hold -> LAND -> disarmed
        s.close()
        wait_for(lambda: ap.mode.value == "AUTO.LAND", 8.0, "the failsafe landing")
        wait_for(lambda: server.vehicle.state.landed and not ap.armed, 15.0, "landed and disarmed")
    print(f"\n2.5 s outage: companion exit {res.exit_code} ({res.reason}); vehicle Hold -> LAND -> "
          f"disarmed; setpoints alone did not re-enter offboard, DO_SET_MODE did "
          f"({time.monotonic() - t_abort:.1f} s after the abort)")


# --------------------------------------------------------------------------- divergence


class DriftingReference:
    """absmc-ext flying a reference that drifts away from the true one at 1 m/s: the tracking
    error (against the true reference) grows without bound."""

    def __init__(self, model):
        self.inner = controllers.make_controller("absmc-ext", model)
        self.t = 0.0
        self.gains = self.inner.gains

    def update(self, state, ref, dt):
        self.t += dt
        p = ref.pos_w_m
        ref = dataclasses.replace(ref, pos_w_m=(p[0] + 1.0 * self.t, p[1], p[2]),
                                  vel_w_m_s=(ref.vel_w_m_s[0] + 1.0, *ref.vel_w_m_s[1:]))
        return self.inner.update(state, ref, dt)

    def reset(self):
        self.t = 0.0
        self.inner.reset()

    @property
    def status(self):
        return self.inner.status


def test_diverging_flight_is_aborted_to_hold_and_land(tmp_path):
    from quadlink.offline.scenarios import load_scenario
    with vehicle_thread("nominal", lockstep=True) as server:
        ctrl = DriftingReference(load_scenario("nominal").model)
        res = fly(fly_config(server.ports["api"], tmp_path, duration_s=20.0, controller_obj=ctrl, mission=dict(max_error_m=1.0)))
        ap = server.vehicle.ap
        landed = server.vehicle.state.landed and not ap.armed
    assert res.outcome is Outcome.ABORTED and res.exit_code == 7, res.reason
    assert "diverging" in res.reason and "--max-error 1 m" in res.reason
    assert landed
    t_abort = res.log["t"][-1]
    assert t_abort < 4.0, t_abort        # 1 m of drift at 1 m/s, plus the controller's lag
    assert_estimates_in_bounds(res, ctrl)


def test_max_error_must_be_positive():
    with pytest.raises(ValueError, match="max_error_m must be a positive"):
        fly_config(1, None, mission=dict(max_error_m=0.0))
    with pytest.raises(ValueError, match="max_error_m must be a positive"):
        fly_config(1, None, mission=dict(max_error_m=math.nan))


@pytest.mark.parametrize("scenario", ["nominal", "disturbed", "unknown_drag", "disturbed_unknown_drag", "sensor_noise"])
def test_adaptive_estimates_stay_inside_their_projection_bounds_offline(scenario):
    from quadlink.offline.scenarios import load_scenario
    from quadlink.offline.simulate import simulate
    scn = load_scenario(scenario)
    for name in ("absmc", "absmc-ext"):
        ctrl = controllers.make_controller(name, scn.model)
        out = simulate(name, scn, controller=ctrl)
        assert_estimates_in_bounds(out, ctrl)
