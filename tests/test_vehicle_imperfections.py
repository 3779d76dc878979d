"""The bundled vehicle's imperfections (sim.toml [imperfections], docs/vehicle.md), each
measured from the outside as a companion would: `quadlink sim --lockstep` in a child process,
a pymavlink client over UDP loopback, only what the vehicle sends. Lockstep makes every run
the same; the wander is seeded."""
import math

import numpy as np
import pytest
from scipy.optimize import curve_fit

from imperfect_vehicle import flying, hover_in_offboard, param, roll_from_quat, set_lockstep_hz, step
from test_vehicle_udp import mavlink, rates

DT_MS = 1.0  # physics step
RATE_TICK_MS = 4.0  # the 250 Hz inner loops sample their demand once a tick


def _rate_step_onset_ms(api, hover: float, p_rad_s: float = 0.5, threshold: float = 0.005) -> float:
    """At 1 kHz lockstep (each setpoint 1 ms, telemetry after each): from the vehicle's time
    when a roll-rate step arrives to the first ATTITUDE whose roll rate shows it, counted in
    the companion's own lockstep clock."""
    set_lockstep_hz(api, 1000.0)
    for _ in range(20):
        step(api, rates(thrust=hover))
    for n in range(1, 300):  # the telemetry of step n describes the vehicle n ms after the step came
        if step(api, rates(p=p_rad_s, thrust=hover))["ATTITUDE"].rollspeed > threshold:
            return n * DT_MS
    raise AssertionError("no roll-rate response within 0.3 s")


def test_rate_loop_delay_is_what_a_rate_step_shows(tmp_path):
    """The response to a rate step shows the configured delay after the setpoint arrives, plus
    at most one 250 Hz rate-loop tick (the delayed demand waits for the loop's next tick, as
    any setpoint does) and one physics step (the telemetry after it, at 1 kHz lockstep)."""
    delay_s = 0.043
    with flying(tmp_path, rate_loop_delay_s=delay_s) as api:
        hover = param(api, "MPC_THR_HOVER")
        hover_in_offboard(api, hover)
        onset = _rate_step_onset_ms(api, hover)
    print(f"rate-loop delay: configured {1e3 * delay_s:.0f} ms, rate step onset {onset:.0f} ms")
    assert 1e3 * delay_s <= onset <= 1e3 * delay_s + RATE_TICK_MS + DT_MS


def _lag_response(t, a, tau, t0):
    """Vertical speed after a thrust step through a first-order lag tau, acting from t0."""
    u = np.maximum(t - t0, 0.0)
    return a * (u - tau * (1.0 - np.exp(-u / tau)))


def test_motor_lag_time_constant_from_a_thrust_step(tmp_path):
    """A collective thrust step in a rate-setpoint hover: the climb rate it builds, fitted as a
    first-order lag with a dead time, gives the motors' time constant within 15 %."""
    tau_s = 0.030
    with flying(tmp_path, motor_tau_s=tau_s) as api:
        hover = param(api, "MPC_THR_HOVER")
        hover_in_offboard(api, hover)
        set_lockstep_hz(api, 1000.0)
        for _ in range(20):
            step(api, rates(thrust=hover))
        vz0 = api.last["LOCAL_POSITION_NED"].vz
        t, vz = [], []
        for n in range(1, 151):  # the companion's lockstep clock: step n ends n ms after the step came
            t.append(n * DT_MS / 1000.0)
            vz.append(vz0 - step(api, rates(thrust=hover + 0.05))["LOCAL_POSITION_NED"].vz)  # climb
    (a, tau, dead), _ = curve_fit(_lag_response, np.array(t), np.array(vz), p0=(1.0, 0.01, 0.0))
    print(f"motor lag: configured {1e3 * tau_s:.0f} ms, fitted {1e3 * tau:.1f} ms "
          f"(dead time {1e3 * dead:.1f} ms, acceleration {a:.3f} m/s^2)")
    assert tau == pytest.approx(tau_s, rel=0.15)
    assert 0.0 <= dead <= (RATE_TICK_MS + DT_MS) / 1000.0


def _ground_truth_on(api, hz: float = 250.0) -> None:
    """HIL_STATE_QUATERNION (the ground truth stream, off by default) at `hz`."""
    ack = api.command(511, mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, 1e6 / hz)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED


WITH_TRUTH = ("ATTITUDE", "LOCAL_POSITION_NED", "HIL_STATE_QUATERNION")


def test_telemetry_latency_against_the_ground_truth(tmp_path):
    """In a roll manoeuvre at 250 Hz lockstep, ATTITUDE matches the ground truth (sent each
    step, current) of the configured latency earlier, and says so in its stamp."""
    latency_s = 0.026
    with flying(tmp_path, telemetry_latency_s=latency_s) as api:
        hover = param(api, "MPC_THR_HOVER")
        hover_in_offboard(api, hover)
        _ground_truth_on(api)
        set_lockstep_hz(api, 250.0)
        att, truth, stamp_lag_ms = [], [], []
        for k in range(120):
            got = step(api, rates(p=0.8 if k < 60 else -0.8, thrust=hover), WITH_TRUTH)
            a, h = got["ATTITUDE"], got["HIL_STATE_QUATERNION"]
            att.append(a.roll)
            truth.append(roll_from_quat(h.attitude_quaternion))
            stamp_lag_ms.append(h.time_usec / 1000.0 - a.time_boot_ms)
    t = 0.004 * np.arange(len(att))  # the companion's lockstep clock: 4 ms a step
    att, truth = np.array(att), np.array(truth)
    lags = np.arange(0.0, 0.060, 1e-4)
    keep = t >= 0.060
    cost = [np.mean((att[keep] - np.interp(t[keep] - lag, t, truth)) ** 2) for lag in lags]
    found = lags[int(np.argmin(cost))]
    print(f"telemetry latency: configured {1e3 * latency_s:.0f} ms, from content {1e3 * found:.1f} ms, "
          f"from stamps {min(stamp_lag_ms):.1f}-{max(stamp_lag_ms):.1f} ms")
    assert found == pytest.approx(latency_s, abs=DT_MS / 1000.0)
    # honest stamps: the truth's time (now) minus the data's time is the latency, to the
    # millisecond time_boot_ms is truncated to
    assert all(abs(lag - 1e3 * latency_s) <= DT_MS for lag in stamp_lag_ms)
    assert np.ptp(truth) > 0.15  # it did roll (0.17 rad)


# Over 300 seeds (sim_bridge.imperfections.Wander sampled as here: 1500 samples tau / 5 apart,
# three axes), the RMS estimate had a relative standard deviation of 3.9 % and the time-constant
# estimate RMS(offset) / RMS(its rate) 3.6 %: the test allows three of them.
WANDER_RMS_REL, WANDER_TAU_REL = 3 * 0.039, 3 * 0.036


def test_estimate_wander_rms_and_time_constant_against_the_ground_truth(tmp_path):
    """On the ground for 300 time constants (a short one, 0.25 s, to keep the test short:
    the statistics depend on duration / tau only), sampled at 20 Hz lockstep:
    LOCAL_POSITION_NED minus the ground truth is
    the wander: its RMS and its time constant (RMS of the offset over RMS of its rate, the
    velocity estimate's error) are the configured ones within three standard errors; it stays
    within its bound of 4 RMS."""
    sigma, tau = 0.2, 0.25
    with flying(tmp_path, wander_m=sigma, wander_z_m=sigma, wander_tau_s=tau, wander_seed=7) as api:
        _ground_truth_on(api)
        set_lockstep_hz(api, 20.0)
        assert api.command(512, mavlink.MAVLINK_MSG_ID_HOME_POSITION).result == mavlink.MAV_RESULT_ACCEPTED
        home = api.wait_type("HOME_POSITION", 2.0)
        lat0, lon0 = math.radians(home.latitude * 1e-7), math.radians(home.longitude * 1e-7)
        pos, vel = [], []
        for _ in range(1500):
            got = step(api, rates(thrust=0.0), WITH_TRUTH)
            lp, h = got["LOCAL_POSITION_NED"], got["HIL_STATE_QUATERNION"]
            north = (math.radians(h.lat * 1e-7) - lat0) * 6371000.0  # metres from home (small offsets)
            east = (math.radians(h.lon * 1e-7) - lon0) * 6371000.0 * math.cos(lat0)
            down = (home.altitude - h.alt) / 1000.0
            pos.append((lp.x - north, lp.y - east, lp.z - down))
            vel.append((lp.vx - h.vx / 100.0, lp.vy - h.vy / 100.0, lp.vz - h.vz / 100.0))
    pos, vel = np.array(pos), np.array(vel)
    rms = math.sqrt(np.mean(pos ** 2))
    tau_found = rms / math.sqrt(np.mean(vel ** 2))
    print(f"wander: configured RMS {sigma} m, tau {tau} s; found RMS {rms:.3f} m, tau {tau_found:.3f} s, "
          f"max |offset| {np.abs(pos).max():.3f} m")
    assert rms == pytest.approx(sigma, rel=WANDER_RMS_REL)
    assert tau_found == pytest.approx(tau, rel=WANDER_TAU_REL)
    assert np.abs(pos).max() <= 4.0 * sigma + 0.01  # the reflection bound, plus the truth's 1e-7 deg
