"""The offline twin's cost (quadlink.offline.twin, docs/twin.md): a flight at rate or attitude
setpoints through the bundled vehicle's inner loops against the same flight at torque (the
law's moments straight to the mixer), both compiled and warm, measured interleaved in this
process so that the machine's load falls on both alike."""
from __future__ import annotations

import statistics
import time

from .core import Row


def twin_rows(quick: bool) -> list[Row]:
    """30 s at 1 kHz physics, control at 100 and 250 Hz, absmc-ext on disturbed_unknown_drag
    (goal: a rates flight costs no more than 2x a torque flight)."""
    from quadlink.offline import engine, twin
    from quadlink.offline.scenarios import load_scenario
    scn = load_scenario("disturbed_unknown_drag")
    dur = 10.0 if quick else 30.0
    reps = 3 if quick else 9
    rows = []
    for rate in (100.0, 250.0):
        fly = {"torque": lambda: engine.fly("absmc-ext", scn, duration_s=dur, control_rate_hz=rate),
               "rates": lambda: twin.fly("absmc-ext", scn, setpoint="rates", duration_s=dur, control_rate_hz=rate),
               "attitude": lambda: twin.fly("absmc-ext", scn, setpoint="attitude", duration_s=dur,
                                            control_rate_hz=rate)}
        for f in fly.values():
            f()  # compiled (or loaded) outside the timing
        wall = {k: [] for k in fly}
        for _ in range(reps):  # interleaved: torque, rates, attitude, torque, ...
            for k, f in fly.items():
                t0 = time.perf_counter()
                f()
                wall[k].append(time.perf_counter() - t0)
        ref = statistics.median(wall["torque"])
        for k in ("rates", "attitude"):
            med = statistics.median(wall[k])
            ratio = med / ref
            rows.append(Row(f"offline twin: {k} flight, {dur:.0f} s, 1 kHz physics, {rate:.0f} Hz control",
                            "s wall", med, (max(wall[k]) - min(wall[k])) / 2, "torque flight, same", ref,
                            "<= 2 x torque", ratio <= 2.0, {"x_real_time": dur / med}))
    return rows


SECTIONS = (twin_rows,)
