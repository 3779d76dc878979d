"""The parameters a flight depends on, read before anything is armed, and the few writes the
companion makes (the lockstep rate; PX4's take-off altitude; with `allow_param_write`,
ArduPilot's GUID_OPTIONS bit 3), each confirmed by its echo and, for the take-off altitude and
a fix, read back. `changed` keeps what the autopilot had
before, for quadlink.companion.restore at the end of the flight. Sans-I/O: fed PARAM_VALUE messages and
`now`, it emits Send and Notice actions through `emit`."""
from __future__ import annotations

from quadlink.companion.actions import Notice, Send
from quadlink.companion.commands import Pending
from quadlink.companion.messages import param_id, param_request, param_set
from quadlink.companion.missionconfig import OPTIONAL_PARAMS, MissionConfig, ParamValue
from quadlink.companion.profiles import ParamFix

LOCKSTEP_RATE = "QL_LOCKSTEP_HZ"


class Parameters:
    def __init__(self, cfg: MissionConfig, profile, vehicle, emit):
        self.cfg, self.profile, self.vehicle = cfg, profile, vehicle
        self._emit = emit
        self.values: dict[str, ParamValue] = {}
        self.pending: dict[str, Pending] = {}
        self.missing: set[str] = set()  # asked for and never answered (or refused)
        self.resolved = False  # all first reads done and fallbacks chosen
        self.lockstep_pending = False  # QL_LOCKSTEP_HZ written, echo awaited
        self.lockstep_rate_ok = False
        self.fix: ParamFix | None = None  # a parameter write in progress (allow_param_write)
        # what this flight changed: name -> (the value before, the value written); restored at the end
        self.changed: dict[str, tuple[float | None, float]] = {}
        self.fix_stage = ""  # "set": waiting for the echo, "verify": for the read-back
        # PX4's take-off altitude: [name, value wanted, stage] (stage "set": the echo awaited,
        # "verify": the read-back, "ok", "refused": the autopilot reported another value)
        self.takeoff: list | None = None

    def value(self, name: str) -> float | None:
        p = self.values.get(name)
        return p.value if p is not None else None

    def served(self) -> dict:
        """What the autopilot itself reported (no config fallbacks)."""
        return {k: v.value for k, v in self.values.items() if v.source == "autopilot"}

    @property
    def done(self) -> bool:
        return self.resolved and not self.pending and not self.lockstep_pending

    def request_all(self, now: float) -> None:
        cfg = self.cfg
        takeoff_alt = getattr(self.profile, "takeoff_alt_param", None)  # written before arming: restored
        # the attitude loop's gains, which attitude setpoints are led over (with a default)
        att_gains = self.profile.attitude_gain_params if cfg.setpoint == "attitude" else ()
        names = (self.profile.hover_thrust_param, self.profile.offboard_loss_param,
                 *self.profile.config_params, *cfg.extra_params, *([takeoff_alt] if takeoff_alt else []),
                 *att_gains)
        for name in names:
            if name in self.values:
                continue
            msg = param_request(self.vehicle, name)
            # optional ones are asked once more only (a vehicle that lacks them stays quiet or
            # says so; either way a second silence is an answer)
            self.pending[name] = Pending(name, msg, now,
                                         attempts=cfg.param_attempts - 1 if name in OPTIONAL_PARAMS
                                         or name in att_gains else 1)
            self._emit(Send(msg))

    def on_text(self, text: str) -> None:
        """The bundled vehicle says when it has no such parameter (PX4 stays silent): no need
        to ask again."""
        for name in list(self.pending):
            if f"unknown parameter '{name}'" in text and not (self.lockstep_pending and name == LOCKSTEP_RATE):
                del self.pending[name]
                self.missing.add(name)

    def on_value(self, msg, now: float) -> None:
        name = param_id(msg)
        self.values[name] = ParamValue(float(msg.param_value), "autopilot")
        fix = self.fix
        if fix is not None and name == fix.name:
            self._on_fix_value(float(msg.param_value), now)
            return
        tk = self.takeoff
        if tk is not None and name == tk[0] and tk[2] in ("set", "verify"):
            self._on_takeoff_value(float(msg.param_value))
            return
        if self.lockstep_pending and name == LOCKSTEP_RATE:
            # The echo of our PARAM_SET; an unchanged value is a refusal: keep retrying it
            # (a late answer to an earlier read looks the same) until the attempts run out.
            if abs(msg.param_value - self.cfg.rate_hz) < 1e-3:
                self.lockstep_pending = False
                self.lockstep_rate_ok = True
                self.pending.pop(name, None)
            return
        self.pending.pop(name, None)

    def _on_takeoff_value(self, value: float) -> None:
        """The echo of the take-off altitude write, or the answer to its read-back. Another
        value while writing may be a late answer to the first read or a refusal: the write is
        resent until the attempts run out; another value read back is the autopilot's."""
        name, wanted, stage = self.takeoff
        if abs(value - wanted) <= 1e-3:  # (float32 on the wire)
            self.takeoff[2] = "ok"
            self.pending.pop(name, None)
            how = "its echo" if stage == "set" else "reading it back (its echo was lost)"
            self._emit(Notice(f"{name} set to {wanted:g} and confirmed by {how}: the take-off climbs there"))
        elif stage == "verify":
            self.takeoff[2] = "refused"
            self.pending.pop(name, None)

    def takeoff_alt_confirmed(self, now: float, alt_m: float) -> bool:
        """PX4 climbs to MIS_TAKEOFF_ALT on NAV_TAKEOFF (its own default otherwise: 2.5 m), so
        before arming the autopilot must report `alt_m` there: written, the write resent until
        its echo comes, and if none comes within the parameter timeout, read back. True once
        it has reported alt_m (or has nothing to write); the first call starts the write."""
        name = getattr(self.profile, "takeoff_alt_param", None)
        if name is None:
            return True
        if self.takeoff is None:
            cur = self.served().get(name)
            if cur is not None and abs(cur - alt_m) <= 1e-3:
                self.takeoff = [name, alt_m, "ok"]
                return True
            self.takeoff = [name, alt_m, "set"]
            self.written(name, alt_m)  # put back at the end, confirmed or not
            self.missing.discard(name)
            msg = param_set(self.vehicle, name, alt_m)
            self.pending[name] = Pending(name, msg, now)
            self._emit(Send(msg))
            return False
        return self.takeoff[2] == "ok"

    def takeoff_alt_failed(self, now: float) -> tuple[bool, str] | None:
        """Why the take-off altitude cannot be confirmed, (whether the autopilot answered,
        why), or None (confirmed, or still trying: a write never echoed is read back)."""
        tk = self.takeoff
        if tk is None or tk[2] == "ok":
            return None
        name, wanted, stage = tk
        if stage != "refused" and name not in self.missing:
            return None  # its attempts are not used up yet
        if stage == "set":
            tk[2] = "verify"
            self.missing.discard(name)
            msg = param_request(self.vehicle, name)
            self.pending[name] = Pending(name, msg, now)
            self._emit(Send(msg))
            return None
        got = self.value(name) if stage == "refused" else None
        what = f"the autopilot reports {got:g}" if got is not None else "no echo and no answer to reading it back"
        return (got is not None,
                f"{name}={wanted:g} could not be confirmed before take-off ({what}): PX4 would climb to its "
                f"own take-off altitude instead. Set it on the autopilot (param set {name} {wanted:g}) or "
                f"fly with --takeoff-alt at the value it has, and check the link; not armed")

    def _on_fix_value(self, value: float, now: float) -> None:
        """The echo of our PARAM_SET, then the answer to the read-back. An unchanged echo is
        kept waiting for (a late answer to an earlier read looks the same) until the
        attempts run out."""
        fix = self.fix
        if abs(value - fix.wanted) > 1e-3:
            return
        if self.fix_stage == "set":
            self.fix_stage = "verify"
            msg = param_request(self.vehicle, fix.name)
            self.pending[fix.name] = Pending(fix.name, msg, now)
            self._emit(Send(msg))
            return
        self.pending.pop(fix.name, None)
        self.fix = None
        self.changed[fix.name] = (fix.current, fix.wanted)
        cur = "not set" if fix.current is None else f"{fix.current:g}"
        self._emit(Notice(f"{fix.name} set to {fix.wanted:g} (was {cur}) and read back: "
                          f"{self.profile.name} now takes SET_ATTITUDE_TARGET thrust as thrust"))

    def resend(self, now: float) -> None:
        for name, p in list(self.pending.items()):
            if now - p.last_sent >= self.cfg.param_retry_s:
                if p.attempts >= self.cfg.param_attempts:
                    del self.pending[name]
                    self.missing.add(name)
                    continue
                p.attempts += 1
                p.last_sent = now
                self._emit(Send(p.msg))

    def resolve(self) -> None:
        """After all reads have finished: config fallbacks for what the autopilot lacks."""
        self.resolved = True
        cfg, pr = self.cfg, self.profile
        for name, fallback in ((pr.hover_thrust_param, cfg.hover_thrust_fallback),
                               (pr.offboard_loss_param, cfg.offboard_loss_s)):
            if name not in self.values:
                self.values[name] = ParamValue(float(fallback), "config")
                self._emit(Notice(f"{name} not served by the autopilot: using {fallback:g} from config",
                                  "warn"))

    def start_lockstep(self, now: float) -> bool | None:
        """Lockstep (ARCHITECTURE.md): a vehicle serving QL_LOCKSTEP_HZ can step by 1/rate
        per setpoint. Whether it does is QL_LOCKSTEP (1: lockstep, 0: real time) when served;
        None: unknown, the loop probes (quadlink.companion.lockstep). Asks for the rate."""
        cfg = self.cfg
        flag = self.value("QL_LOCKSTEP")
        if not cfg.want_lockstep or self.value(LOCKSTEP_RATE) is None or (flag is not None and flag < 0.5):
            return False
        self.lockstep_pending = True
        msg = param_set(self.vehicle, LOCKSTEP_RATE, cfg.rate_hz)
        self.pending[LOCKSTEP_RATE] = Pending(LOCKSTEP_RATE, msg, now)
        self._emit(Send(msg))
        return True if flag is not None else None

    def lockstep_refused(self) -> bool:
        """The lockstep rate write went unconfirmed (once: it is then forgotten)."""
        if self.lockstep_pending and LOCKSTEP_RATE in self.missing:
            self.lockstep_pending = False
            return True
        return False

    def written(self, name: str, value: float) -> None:
        """A parameter the flight writes (PX4's MIS_TAKEOFF_ALT): its value before is restored
        at the end, when the autopilot had served one that differs."""
        old = self.value(name) if name in self.served() else None
        if old is not None and abs(old - value) > 1e-6 and name not in self.changed:
            self.changed[name] = (old, value)

    def start_thrust_fix(self, now: float) -> str | None:
        """Does the autopilot read thrust as thrust? None if it does or a fix is under way;
        otherwise why the flight must not go on (nothing the companion may write fixes it)."""
        fix = self.profile.thrust_fix(self.served())
        if fix is None:
            return None
        if fix.wanted is None or not self.cfg.allow_param_write:
            return fix.message
        self.fix, self.fix_stage = fix, "set"
        self.missing.discard(fix.name)
        msg = param_set(self.vehicle, fix.name, fix.wanted)
        self.pending[fix.name] = Pending(fix.name, msg, now)
        self._emit(Notice(f"{fix.name} is {fix.current:g}: setting it to {fix.wanted:g} (--allow-param-write) "
                          f"so that SET_ATTITUDE_TARGET thrust is thrust, not a climb rate"))
        self._emit(Send(msg))
        return None

    def fix_failed(self) -> str | None:
        """Why the fix in progress failed (its write or read-back went unanswered), or None."""
        fix = self.fix
        if fix is None or fix.name not in self.missing:
            return None
        got = self.value(fix.name)
        now_is = f"it reports {got:g}" if got is not None else "no answer"
        return (f"{fix.name}={fix.wanted:g} was not {'accepted' if self.fix_stage == 'set' else 'read back'} "
                f"({now_is}): set it on the autopilot (param set {fix.name} {fix.wanted:g}); "
                f"not flying thrust as a climb rate")

    def problems(self) -> list[str]:
        out = []
        tk = self.takeoff
        writing = tk[0] if tk is not None and tk[2] in ("set", "verify") else None
        reads = sorted(n for n in self.pending if n != writing)
        if reads:
            out.append("parameters not read yet: " + ", ".join(reads))
        if writing:
            out.append(f"take-off altitude {writing}={tk[1]:g} not confirmed yet")
        if self.lockstep_pending:
            out.append(f"lockstep rate {LOCKSTEP_RATE}={self.cfg.rate_hz:g} not confirmed")
        if self.fix is not None:
            out.append(f"{self.fix.name}={self.fix.wanted:g} not confirmed yet")
        return out
