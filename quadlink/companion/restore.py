"""Putting back the parameters a flight changed on the autopilot (ArduPilot's GUID_OPTIONS
bit 3, written with `allow_param_write`; PX4's MIS_TAKEOFF_ALT, written before every take-off),
once no thrust setpoint will follow: at the end of every flight that wrote one, completed,
aborted or interrupted. Each value is written back, its echo awaited and read back, as the
write itself was (quadlink.companion.params).

`ParamRestore` is sans-I/O (fed PARAM_VALUE messages and `now`, it returns what to send);
`restore_params(flight)` runs it over the flight's link for at most `timeout_s`."""
from __future__ import annotations

import time

from quadlink.companion.outcome import Outcome
from quadlink.companion.messages import param_id, param_request, param_set

RETRY_S = 0.5


class ParamRestore:
    def __init__(self, vehicle, changed: dict):
        self.vehicle = vehicle
        # name -> [value to restore, stage ("set": the echo awaited, "verify": the read-back), last sent]
        self.todo = {name: [old, "set", -1e9] for name, (old, _) in changed.items() if old is not None}
        self.restored: list[str] = []

    @property
    def done(self) -> bool:
        return not self.todo

    def tick(self, now: float) -> list:
        """The writes and read-backs due now (first, or again after RETRY_S)."""
        out = []
        for name, item in self.todo.items():
            old, stage, last = item
            if now - last >= RETRY_S:
                item[2] = now
                out.append(param_set(self.vehicle, name, old) if stage == "set"
                           else param_request(self.vehicle, name))
        return out

    def on_value(self, msg, now: float) -> list:
        name = param_id(msg)
        item = self.todo.get(name)
        if item is None or abs(float(msg.param_value) - item[0]) > 1e-3:
            return []  # another parameter, or an answer from before the write
        if item[1] == "set":
            item[1], item[2] = "verify", now
            return [param_request(self.vehicle, name)]
        del self.todo[name]
        self.restored.append(name)
        return []


def restore_params(flight, timeout_s: float = 3.0, wait: bool = True) -> list[dict]:
    """Write back what the flight changed; says what was restored, or what to set by hand.
    `wait` false (a second Ctrl-C, a lost link): one write each, unconfirmed."""
    prm = flight.mission.prm
    link, say = flight.link, flight.say
    r = ParamRestore(flight.mission.vehicle, prm.changed)
    t0 = time.monotonic()
    for msg in r.tick(0.0):
        link.send(msg)
    while wait and not r.done and time.monotonic() - t0 < timeout_s:
        link.wait(0.05)
        for m in link.receive():
            if m.get_type() == "PARAM_VALUE" and m.get_srcSystem() == flight.mission.vehicle.sysid:
                for out in r.on_value(m, time.monotonic() - t0):
                    link.send(out)
        for out in r.tick(time.monotonic() - t0):
            link.send(out)
    report = []
    for name, (old, set_to) in prm.changed.items():
        ok = name in r.restored
        report.append({"name": name, "was": old, "set": set_to, "restored": ok})
        if ok:
            say(f"{name} restored to {old:g} (this flight had set it to {set_to:g}) and read back")
        elif old is None:
            say(f"{name} was not served before this flight set it; left at {set_to:g}", "warn")
        else:
            why = "written once, unconfirmed" if not wait else f"no confirmation within {timeout_s:g} s"
            say(f"{name} not restored to {old:g} ({why}): set it back yourself, e.g. param set "
                f"{name} {old:g}", "warn")
    return report


def restore_at_end(flight) -> None:
    """What the flight changed on the autopilot goes back, once no thrust setpoint follows
    (a second Ctrl-C or a lost link: one unconfirmed write, no waiting for an answer)."""
    if flight.mission is not None and flight.mission.prm.changed:
        fin = flight.finished
        hurry = fin is not None and fin.outcome in (Outcome.INTERRUPTED_UNCONFIRMED, Outcome.LINK_LOST)
        try:
            flight.params_restored = restore_params(flight, wait=not hurry)
        except Exception as e:  # never in place of the flight's own outcome or error
            flight.say(f"could not restore {', '.join(flight.mission.prm.changed)} ({type(e).__name__}: "
                       f"{e}): set them back yourself", "error")
