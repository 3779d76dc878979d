"""The parameter server: the personality's table (sim_bridge/vehicle_config.py) served over
the MAVLink PARAM protocol, as PX4's mavlink parameter manager and ArduPilot's AP_Param.

PARAM_REQUEST_LIST sends every parameter, PARAM_REQUEST_READ one (by index or name),
PARAM_SET changes a writable one after checking it (finite, in range, a whole number where
it must be, a consistent gain set) and always echoes the value it now has, so a refusal is
visible to the sender as the unchanged value (plus a STATUSTEXT saying why).
"""
from __future__ import annotations

import math

from .common import SEV_WARNING, Outbox, mavlink, param_name
from ..personality import Personality
from ..vehicle_config import SimConfig, check_lockstep_hz, gains_from_params, initial_param_values


class ParamServer:
    """Parameter values (`values`, name -> float) and the inner-loop gains they make."""

    def __init__(self, cfg: SimConfig, pers: Personality, outbox: Outbox):
        self.pers = pers
        self.out = outbox
        self.defs = pers.param_defs
        self.by_name = pers.param_by_name
        self._index = {d.name: i for i, d in enumerate(self.defs)}
        self.values = initial_param_values(cfg, self.defs)
        # The inner-loop gains are parameters only where they are served (PX4 names)
        self._gains_served = "MC_ROLLRATE_P" in self.by_name
        self.gains = gains_from_params(self.values) if self._gains_served else cfg.gains
        self.gains_version = 0

    def q(self, what: str) -> float:
        """A quantity in SI units from the personality's parameter for it."""
        return self.pers.quantity(self.values, what)

    @property
    def lockstep_steps(self) -> int:
        """1 kHz physics steps per received setpoint in lockstep."""
        return check_lockstep_hz(self.values["QL_LOCKSTEP_HZ"])

    def _param_value(self, index: int):
        d = self.defs[index]
        return mavlink.MAVLink_param_value_message(d.name.encode(), self.values[d.name],
                                                   mavlink.MAV_PARAM_TYPE_REAL32, len(self.defs), index)

    def on_request_list(self, msg, link) -> None:
        for i in range(len(self.defs)):
            self.out.send(self._param_value(i), link)

    def on_request_read(self, msg, link) -> None:
        if msg.param_index >= 0:
            if msg.param_index >= len(self.defs):
                self.out.statustext(SEV_WARNING, f"Param index {msg.param_index} out of range (0..{len(self.defs) - 1})")
                return
            self.out.send(self._param_value(msg.param_index), link)
            return
        name = param_name(msg.param_id)
        if name not in self.by_name:
            self.out.statustext(SEV_WARNING, f"Param read: unknown parameter {name!r}")
            return
        self.out.send(self._param_value(self._index[name]), link)

    def on_set(self, msg, link) -> None:
        name = param_name(msg.param_id)
        d = self.by_name.get(name)
        if d is None:
            self.out.statustext(SEV_WARNING, f"Param set refused: unknown parameter {name!r}")
            return
        index = self._index[name]
        value = float(msg.param_value)
        reason = None
        if not d.writable:
            reason = f"{name} is read-only"
        elif not math.isfinite(value):
            reason = f"{name} must be finite, not {value}"
        elif not (d.lo <= value <= d.hi):
            reason = f"{name}={value:g} outside [{d.lo:g}, {d.hi:g}] {d.unit}".rstrip()
        elif d.integer and value != round(value):
            reason = f"{name} must be a whole number (a bitmask), not {value:g}"
        elif name == "QL_LOCKSTEP_HZ":
            try:
                check_lockstep_hz(value)
            except ValueError as e:
                reason = str(e)
        if reason is None and d.source.startswith("gains."):
            try:
                gains = gains_from_params({**self.values, name: value})
            except ValueError as e:
                reason = str(e)
            else:
                self.gains = gains
                self.gains_version += 1
        if reason is not None:
            self.out.statustext(SEV_WARNING, f"Param set refused: {reason}")
        else:
            self.values[name] = value
        # Echo the (new or unchanged) value, as the parameter protocol asks.
        self.out.send(self._param_value(index), link)
