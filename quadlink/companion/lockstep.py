"""Lockstep (ARCHITECTURE.md): the vehicle serves QL_LOCKSTEP_HZ and each setpoint advances its
physics by exactly 1/rate, so the companion's clock is the vehicle's simulated time (a step
count) and it waits for the telemetry after each setpoint instead of sleeping. Link loss is
still judged on the wall clock.

`probe_lockstep` tells a lockstep vehicle from a real-time one when it does not say
(QL_LOCKSTEP); `run_lockstep` is the flight's loop then. Both drive a
quadlink.companion.offboard.Flight.
"""
from __future__ import annotations

import time

from pymavlink.dialects.v20 import common as mavlink2

from quadlink.base.stats import Intervals
from quadlink.companion.messages import command_long

# Streams a lockstep vehicle need not send: it has no other client on this link, and each
# costs a parse per step.
LOCKSTEP_UNUSED_STREAMS = ("ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT", "ALTITUDE", "ATTITUDE_TARGET",
                           "VFR_HUD")


def switch_off_unused_streams(link, vehicle) -> None:
    for name in LOCKSTEP_UNUSED_STREAMS:
        msg_id = getattr(mavlink2, f"MAVLINK_MSG_ID_{name}")
        link.send(command_long(vehicle, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, -1.0))


def newer(msg, old) -> bool:
    """A telemetry message stamped after `old` (vehicle time; ms resolution suffices up to the
    500 Hz maximum rate)."""
    return msg is not None and (old is None or msg.time_boot_ms > old.time_boot_ms)


def probe_lockstep(flight, n: int = 6) -> bool:
    """Does the vehicle step its simulation by one period per setpoint? (It serves
    QL_LOCKSTEP_HZ but not QL_LOCKSTEP.) Send `n` neutral setpoints back to back, each
    after the telemetry of the previous one: a lockstep vehicle answers each at once,
    its clock advancing by exactly n/QL_LOCKSTEP_HZ, and then stays silent; a real-time
    vehicle keeps streaming on its own clock."""
    tel, link = flight.mission.tel, flight.link
    # A first setpoint takes a lockstep vehicle out of its real-time fallback; whatever
    # it had in flight from a real-time tick arrives meanwhile and is not counted.
    link.send(flight.idle_setpoint())
    until = time.monotonic() + 0.03
    while time.monotonic() < until:
        link.wait(until - time.monotonic())
        flight.drain()
    stamps = []
    wall0 = None
    for _ in range(n):
        prev = tel.attitude
        link.send(flight.idle_setpoint())
        until = time.monotonic() + 0.1
        while not newer(tel.attitude, prev) and time.monotonic() < until:
            link.wait(until - time.monotonic())
            flight.drain()
        if not newer(tel.attitude, prev):
            flight.say("lockstep probe: no telemetry within 0.1 s of a setpoint: real time")
            return False
        stamps.append(tel.attitude.time_boot_ms)
        if wall0 is None:
            wall0 = time.monotonic()
    wall = time.monotonic() - wall0
    steps = [b - a for a, b in zip(stamps, stamps[1:])]
    advance_s = (stamps[-1] - stamps[0]) / 1000.0
    last = tel.attitude
    until = time.monotonic() + 0.06
    while time.monotonic() < until:
        link.wait(until - time.monotonic())
        flight.drain()
    silent = tel.attitude is last
    step = advance_s / (n - 1)
    regular = max(steps) - min(steps) <= 2  # stamps are whole milliseconds, truncated
    # Silence is the telling sign: a real-time vehicle streams ATTITUDE at >= 10 Hz whatever
    # we do (and answered each probe only because its stream came round). Wall time is
    # reported but not used: on a loaded machine round trips can take as long as a step.
    lockstep = silent and regular and step > 0.0
    flight.say(f"lockstep probe: {n - 1} setpoints advanced the vehicle {1e3 * advance_s:.0f} ms "
               f"(steps {steps} ms) in {1e3 * wall:.1f} ms of wall time, then it "
               f"{'stayed silent' if silent else 'kept streaming'}: {'lockstep' if lockstep else 'real time'}")
    if lockstep and abs(step - 1.0 / flight.cfg.mission.rate_hz) > 1.5e-3:
        flight.mission.lockstep_rate_ok = False
    return lockstep


def run_lockstep(flight) -> None:
    ms, link, tel = flight.mission, flight.link, flight.mission.tel
    # From here the clock is the vehicle's: continuous with the wall clock used so far.
    flight.lock_base = time.monotonic() - flight.mono0
    flight.lock_steps = 0
    flight.lockstep = True
    flight.drain()  # telemetry paced in real time before the switch is old now
    wall_ticks = Intervals()  # wall-clock step rate and jitter; lockstep has no lateness
    # A setpoint or its telemetry lost on the way (rare on loopback): send it again. If it
    # was the telemetry that was lost, the vehicle steps twice for one step of ours; the
    # count is reported (lockstep_resends) and the tests require zero.
    resend_after = 0.25
    while not ms.done:
        now = flight.now()
        flight.check_interrupts()
        flight.heartbeat()
        flight.execute(ms.tick(now))
        if ms.done:
            break
        t_wall = time.perf_counter()
        wall_ticks.add(t_wall)
        att0, pos0 = tel.attitude, tel.position
        msg = flight.control_tick(now, 0.0, send_always=True)
        # Wait for the telemetry of the next step: a new ATTITUDE and LOCAL_POSITION_NED
        # (only ATTITUDE while the estimator has no position yet: a cold autopilot's preflight).
        sent_wall = time.monotonic()
        while True:
            if newer(tel.attitude, att0) and (pos0 is None or newer(tel.position, pos0)):
                break
            link.wait(0.05)
            _drain_lockstep(flight)
            if ms.done:
                break
            if time.monotonic() - sent_wall > resend_after and msg is not None:
                flight.lockstep_resends += 1
                link.send(msg)
                sent_wall = time.monotonic()
            if not flight.check_link():
                break
            flight.check_interrupts()
        flight.lock_steps += 1
        flight.status(flight.now())
    flight.sched = None
    flight.wall_ticks = wall_ticks


def _drain_lockstep(flight) -> None:
    # Messages of the step being waited for belong to the step's end time.
    for m in flight.received():
        if m.get_type() in ("ATTITUDE", "LOCAL_POSITION_NED") and m.get_srcSystem() == flight.mission.vehicle.sysid:
            flight.telemetry_wall = time.monotonic()
        flight.execute(flight.mission.handle(m, flight.now() + 1.0 / flight.cfg.mission.rate_hz))
    flight.check_restart()
