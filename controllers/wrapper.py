"""The thin Python face of a compiled law: `update(state, reference, dt) -> Command`, `reset()`,
`set_gains()`, `status`, and the hold/raise policy on non-finite input (SPEC departure 8).

Policy: if any used input (state, or reference position, velocity, acceleration, yaw and its
derivatives) is NaN or infinite, or the computed command is, the controller changes none of
its state and returns its last safe command with diag.held = True; if it has no earlier
command (first update, or after reset()) it raises controllers.types.NonFiniteInput naming the
offending fields. The check sums the inputs: a sum that overflows (inputs near 1e308) counts
as non-finite too.

All of a controller's state lives in its memory array (`mem`), its gains in `g` (layouts in
controllers.kernel): the compiled offline loop flies a controller by handing it these arrays.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
from numba import types

from . import kernel as K
from .common import DIAG_OK, DIAG_SAT, ControllerStatus, new_command, nonfinite_fields
from .params import ModelParams
from .types import Command, NonFiniteInput, Reference, State

# every law's Python entry point has this signature: compiled for it once (and cached), then
# no other, so an int or numpy float in a state converts instead of compiling a new variant
_V3, _F = types.UniTuple(types.float64, 3), types.float64
CALL_SIGNATURE = (_V3,) * 7 + (_F, _F, _F, _F, types.float64[::1], types.int64, types.int64)


def prepare(dispatcher):
    """A law's compiled entry point for CALL_SIGNATURE (compiled, or loaded from the cache, on
    first use). Called directly, not through the dispatcher: choosing among signatures costs
    more than the law (a tuple of other types is converted by the caller)."""
    if not dispatcher.signatures:
        K.announce_compile(f"controllers: {dispatcher.__name__}", dispatcher, dispatcher.compile,
                           CALL_SIGNATURE)
        dispatcher.disable_compile()
    return dispatcher.overloads[dispatcher.signatures[0]].entry_point


class ControllerBase:
    """What every controller shares: gains and memory arrays, the hold/raise policy."""

    name = "base"
    _gains_cls = None
    _law = None  # the compiled law (inp, dt, g, mem, out) -> code: what the offline engine flies
    _call = None  # the law's compiled Python entry (CALL_SIGNATURE) -> the command as tuples
    _law_mem = 0  # the law's own memory, after the common block

    def __init__(self, model: ModelParams, gains=None, *, entry: bool = True):
        if not isinstance(model, ModelParams):
            raise TypeError(f"model must be a controllers.params.ModelParams, not {type(model).__name__}")
        gains = self._gains_cls() if gains is None else gains
        self._check_gains(gains)
        self.model = model
        wn = gains.filter_wn_rad_s
        if not (isinstance(wn, (int, float)) and wn > 0.0 and math.isfinite(wn)):
            raise ValueError(f"command filter natural frequency must be > 0, not {wn!r}")
        self._wn = float(wn)
        self._model_block = K.model_block(model)
        self._model_block[K.G_WN] = self._wn
        self._model_block[K.G_NWN] = -self._wn
        self._n_g = len(self._model_block) + len(self._law_gains(gains))
        self._n_mem = K.M_LAW + self._law_mem
        n = self._n_g + self._n_mem
        # one array holds gains, memory and the law's scratch (one argument to convert a call)
        self._buf = np.zeros(n + K.N_INP + K.NOUT)
        self._g = self._buf[:self._n_g]
        self._mem = self._buf[self._n_g:n]
        self._last: Command | None = None
        # now, not in the middle of a flight; entry=False: for a compiled caller that flies
        # the law itself (the offline engine), loaded only if update() is ever called
        self._entry = prepare(self._call) if entry else None
        self.set_gains(gains)
        self._reset_law()

    def _check_gains(self, gains) -> None:
        if type(gains) is not self._gains_cls:
            raise TypeError(f"{type(self).__name__} needs {self._gains_cls.__name__}, not {type(gains).__name__}")

    def set_gains(self, gains) -> None:
        """Swap gains (PX4 style setter). The command filter's frequency is fixed at
        construction; estimates and integrators are kept (projected onto new bounds)."""
        self._check_gains(gains)
        self.gains = gains
        self._g[:] = self._model_block + self._law_gains(gains)

    def _law_gains(self, gains) -> list:
        raise NotImplementedError

    def reset(self) -> None:
        """Back to the just-constructed state: filter at rest, estimates and integrators at
        their initial values, no last output (so a NaN input raises again)."""
        self._mem[:] = 0.0
        self._last = None
        self._reset_law()

    def _reset_law(self) -> None:  # estimates / integrators of the concrete law
        pass

    @property
    def arrays(self):
        """(g, mem): the law's gains and memory, for a compiled caller (the offline engine)."""
        return self._g, self._mem

    def sync(self) -> None:
        """After a compiled caller (the offline engine) moved the memory on: the last safe
        command as a Command again, for the hold policy."""
        m = self._mem
        if not m[K.M_HAS_LAST]:
            self._last = None
            return
        o = K.OUT.unpack(m[K.M_LAST:K.M_LAST + K.NOUT])
        last = self._command((0, o["u1"], (o["u2"], o["u3"], o["u4"]),
                              (o["phi_d"], o["theta_d"], o["psi_d"]), (o["p"], o["q"], o["r"]),
                              bool(o["sat"]), o["sliding"], o["c1"], o["rho"], o["bias"]))
        if m[K.M_HELD]:
            last = dataclasses.replace(last, diag=dataclasses.replace(last.diag, held=True))
        self._last = last

    def update(self, state: State, reference: Reference, dt: float) -> Command:
        """One control step: state and reference at this instant, dt [s] since the last."""
        r = reference
        entry = self._entry
        if entry is None:
            entry = self._entry = prepare(self._call)
        try:
            res = entry(state.pos_w_m, state.vel_w_m_s, state.euler_rad, state.euler_rate_rad_s,
                        r.pos_w_m, r.vel_w_m_s, r.acc_w_m_s2, r.yaw_rad, r.yaw_rate_rad_s,
                        r.yaw_acc_rad_s2, dt, self._buf, self._n_g, self._n_mem)
        except (TypeError, ValueError):  # not float tuples (lists, strings, None): converted or refused
            res = entry(*self._as_floats(state, reference), self._as_float(dt),
                        self._buf, self._n_g, self._n_mem)
        if res[0]:
            return self._hold(state, reference, res[0])
        cmd = self._command(res)
        self._last = cmd
        return cmd

    def _command(self, res) -> Command:
        return new_command(res[1], res[2], res[3], res[4], DIAG_SAT if res[5] else DIAG_OK)

    @staticmethod
    def _as_float(v) -> float:
        try:
            return float(v)
        except (TypeError, ValueError):
            raise TypeError(f"dt must be a number of seconds, not {v!r}") from None

    def _as_floats(self, state, reference) -> tuple:
        r = reference
        try:
            groups = (state.pos_w_m, state.vel_w_m_s, state.euler_rad, state.euler_rate_rad_s,
                      r.pos_w_m, r.vel_w_m_s, r.acc_w_m_s2)
            if any(len(v) != 3 for v in groups):
                raise ValueError
            return (*(tuple(float(v) for v in grp) for grp in groups), float(r.yaw_rad),
                    float(r.yaw_rate_rad_s), float(r.yaw_acc_rad_s2))
        except (TypeError, ValueError, AttributeError):
            raise TypeError(f"{self.name}: state and reference must hold numbers in 3-vectors, not "
                            f"{state!r}, {reference!r}") from None

    def _hold(self, state: State, reference: Reference, code: int) -> Command:
        why = "input" if code in (K.HELD_INPUT, K.RAISE_INPUT) else "command"
        last = self._last
        if code >= K.RAISE_INPUT or last is None:
            bad = nonfinite_fields(state, reference)
            detail = ", ".join(bad) if bad else "the computed command was non-finite"
            raise NonFiniteInput(
                f"{self.name}: non-finite {why} ({detail}) on the first update since construction "
                f"or reset(); there is no earlier safe command to hold")
        if not last.diag.held:
            last = dataclasses.replace(last, diag=dataclasses.replace(last.diag, held=True))
            self._last = last
        return last

    def _status_common(self) -> dict:
        m = self._mem
        fs = m[K.M_FS:K.M_FS + 4].tolist() if m[K.M_HAS_FS] else (0.0, 0.0, 0.0, 0.0)
        return dict(name=self.name, updates=int(m[K.M_UPDATES]), dt_s=float(m[K.M_DT]),
                    saturated=bool(m[K.M_SAT]), held=bool(m[K.M_HELD]),
                    omega_r_est_rad_s=float(m[K.M_WR]),
                    filter_euler_rad=(fs[0], fs[2]), filter_rate_rad_s=(fs[1], fs[3]))

    @property
    def status(self) -> ControllerStatus:
        return ControllerStatus(**self._status_common())
