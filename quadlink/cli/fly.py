"""`quadlink fly`: take control of an autopilot in offboard mode (PX4 OFFBOARD, ArduPilot GUIDED),
fly a reference trajectory with one of the controllers, and hand the vehicle back (hold, land,
disarm) whatever happens. The autopilot is identified from its heartbeat (docs/autopilots.md).

The work is in quadlink.companion.offboard (`fly(FlyConfig)`), quadlink.companion.mission and quadlink.mavlink.link; this
module only turns arguments into a FlyConfig and the result into output and an exit status.
"""
from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

from quadlink.base.gains import controller_names
from quadlink.companion.mission import EXIT_CODES, EXIT_CONNECT_FAILED
from quadlink.companion.missionconfig import TAKEOFF_ALT_M

DEFAULT_STEADY_FROM_S = 10.0  # without a scenario: the paper's steady window, t >= 10 s
# What only a profile sets (no flag of its own): the rest of its values are flags' defaults.
PROFILE_ONLY = ("hover_thrust", "rate_limit_rad_s", "profile_autopilot", "profile_path")

EPILOG = """\
setpoint levels:
  rates     SET_ATTITUDE_TARGET body rates + normalized thrust (PX4, ArduPilot, bundled vehicle)
  attitude  SET_ATTITUDE_TARGET quaternion + normalized thrust
  torque    SET_ACTUATOR_CONTROL_TARGET moments + thrust: the paper's full attitude laws run in
            the companion. The bundled vehicle as PX4 only (quadlink sim / quadlink demo).
  position  SET_POSITION_TARGET_LOCAL_NED: the reference's position, velocity and acceleration
            for the autopilot's own position controller (the law is not sent): the baseline.

ArduPilot (ArduCopter 4.2+): GUIDED is the offboard mode. ArduCopter reads SET_ATTITUDE_TARGET's
thrust as a climb rate unless GUID_OPTIONS has bit 3 (8): the flight stops before arming and
says so (exit 2) unless --allow-param-write lets it set the bit and read it back.

exit status:
""" + "\n".join(f"  {code:<4} {text}" for code, text in sorted(EXIT_CODES.items())) + """

examples:
  quadlink sim &                                  # the bundled vehicle, PX4 SITL ports
  quadlink fly --scenario disturbed_unknown_drag  # absmc-ext on the helix, rate setpoints
  quadlink fly --controller bsc --setpoint torque --rate 250 --plot
  quadlink fly --connect udpout:192.168.1.20:14580 --trajectory circle --duration 20
  quadlink sim --autopilot ardupilot &            # the bundled vehicle as ArduCopter (SITL ports)
  quadlink fly --connect tcp:127.0.0.1:5760 --allow-param-write
"""


def add_parser(sub):
    p = sub.add_parser(
        "fly", help="fly a controller against an autopilot over MAVLink (offboard)",
        description="Connect to an autopilot (PX4, ArduPilot's ArduCopter, or the bundled vehicle of "
                    "`quadlink sim`), arm, take off, switch to offboard (ArduPilot: GUIDED) and fly "
                    "a reference trajectory with one of the "
                    "controllers, streaming setpoints at a fixed rate; then hold, land and disarm. "
                    "Ctrl-C at any point hands the vehicle to hold and lands it (Ctrl-C again "
                    "leaves at once). Against a lockstep vehicle the flight runs in simulated time.",
        epilog=EPILOG, formatter_class=_Formatter)
    p.add_argument("--connect", default="udpin:0.0.0.0:14540", metavar="URL",
                   help="udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or a serial DEVICE,BAUD "
                        "(default udpin:0.0.0.0:14540, where PX4 SITL and `quadlink sim` send; "
                        "ArduPilot SITL: tcp:127.0.0.1:5760 or udpin:0.0.0.0:14550)")
    p.add_argument("--controller", default="absmc-ext", help=f"{', '.join(controller_names())} (default absmc-ext)")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--trajectory", default=None,
                     help="hover, step, circle, helix or figure8 (default helix), anchored where the "
                          "vehicle is when offboard starts")
    src.add_argument("--scenario", default=None,
                     help="a scenario of configs/scenarios (its trajectory, duration and steady window; "
                          "start the bundled vehicle with the same --scenario for its truth)")
    p.add_argument("--setpoint", choices=("rates", "attitude", "torque", "position"), default="rates",
                   help="setpoint level (default rates; torque: bundled vehicle only; position: the "
                        "autopilot's own position controller flies the reference, the baseline)")
    p.add_argument("--rate", type=float, default=100.0, metavar="HZ",
                   help="setpoint rate, 10-500 Hz (default 100; lockstep needs 1000/N)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="seconds of trajectory in offboard (default: the scenario's, else 30)")
    p.add_argument("--takeoff-alt", type=float, default=TAKEOFF_ALT_M, metavar="M",
                   help=f"takeoff altitude above home (default {TAKEOFF_ALT_M:g} m)")
    p.add_argument("--hold", type=float, default=2.0, metavar="S",
                   help="seconds in hold after the trajectory, before landing (default 2)")
    p.add_argument("--log", default=None, metavar="DIR",
                   help="log directory: flight.csv, flight.tlog (all MAVLink traffic), metrics.json, "
                        "events.log (default ./quadlink-logs/fly-<time>)")
    p.add_argument("--plot", action="store_true", help="write the figures of `compare` into LOG_DIR/figures")
    p.add_argument("--json", action="store_true", help="print the metrics as one JSON object (as `simulate --json`)")
    p.add_argument("--signing-key", default=None, metavar="FILE",
                   help="sign outgoing MAVLink 2 frames with this key (see `quadlink keygen`) and "
                        "accept only signed frames")
    p.add_argument("--connect-timeout", type=float, default=5.0, metavar="S",
                   help="seconds to wait for the autopilot's heartbeat (default 5)")
    p.add_argument("--preflight-timeout", type=float, default=90.0, metavar="S",
                   help="seconds to wait for the autopilot to be ready to arm: attitude and position "
                        "estimates, its pre-arm checks, its version (default 90: a cold EKF takes "
                        "30-40 s); progress every 5 s says what is still missing")
    p.add_argument("--switch", choices=("tanh", "sign"), default=None, help="sliding-mode switch (absmc, absmc-ext)")
    p.add_argument("--gains", default=None, metavar="NAME|FILE",
                   help="controller gains: a TOML in the format of configs/controllers.toml (the keys it leaves "
                        "out keep those defaults), or a name in configs/gains (autopilot: for a real "
                        "autopilot's rate loop)")
    p.add_argument("--vehicle", default=None, metavar="NAME|FILE",
                   help="what the controllers are told about the vehicle, instead of the paper's: a "
                        "name in configs/vehicles (arducopter-sitl, px4-sih) or a TOML in the format of "
                        "configs/vehicle.toml whose [vehicle] keys replace those defaults (e.g. only "
                        "the drag: kfx_n_s_m = rho * mass_kg from an absmc-ext flight's rho estimates; "
                        "docs/autopilots.md)")
    p.add_argument("--profile", default=None, metavar="NAME|FILE",
                   help="fly with everything a vehicle profile from `quadlink identify` holds: the "
                        "hover thrust, the drag the laws are told, the rate loop's delay and lag for "
                        "the latency compensation, the estimate's options and the rate limit; a flag "
                        "given as well overrides its one value; NAME: configs/profiles/NAME.toml "
                        "(docs/identify.md)")
    p.add_argument("--no-lockstep", action="store_true",
                   help="fly in real time even if the vehicle offers lockstep")
    p.add_argument("--rate-loop-delay", type=float, default=None, metavar="S",
                   help="the autopilot's rate loop as dead time [s] the latency compensation "
                        "predicts over, besides the link's (default 0; measured: ArduCopter 4.7 "
                        "SITL 0.03, PX4 1.15 SIH 0.06; docs/autopilots.md)")
    p.add_argument("--rate-loop-tau", type=float, default=None, metavar="S",
                   help="the autopilot's rate loop as a first-order lag [s] (default 0.02; "
                        "measured: ArduCopter 4.7 SITL 0.015, PX4 1.15 SIH 0.05)")
    p.add_argument("--position-delay", type=float, default=None, metavar="S",
                   help="the autopilot's position estimate's own delay [s]: the position and "
                        "velocity are predicted this much further (default 0)")
    p.add_argument("--learn-hover", action="store_true",
                   help="learn the hover thrust in flight from the climb the collective gives, "
                        "instead of believing the autopilot's parameter (MPC_THR_HOVER, "
                        "MOT_THST_HOVER) throughout")
    p.add_argument("--velocity-from-position", type=float, default=None, metavar="TAU",
                   help="take the velocity's slow part (time constant TAU s) from the autopilot's "
                        "position estimate, where its velocity estimate disagrees with it (PX4 "
                        "SIH: TAU 1; default 0: off; docs/autopilots.md)")
    p.add_argument("--no-rotor-limits", action="store_true",
                   help="the autopilot allocates (rate or attitude setpoints) and its rotors are not "
                        "the model's: their range neither cuts the laws' yaw moment nor counts as "
                        "saturation (which freezes the adaptation); thrust and tilt limits still do")
    p.add_argument("--track-integral", type=float, default=None, metavar="KI",
                   help="an integral loop around the law [1/s]: it is given the reference shifted "
                        "until the vehicle sits on it, for a steady push it has no term for (wind; "
                        "0.5 suits the bundled gains; default 0: off; docs/autopilots.md)")
    p.add_argument("--max-error", type=float, default=5.0, metavar="M",
                   help="abort to hold and land (exit 7) when the tracking error exceeds this "
                        "(default 5 m, where a flight counts as diverged)")
    p.add_argument("--allow-param-write", action="store_true",
                   help="let the companion set the autopilot parameters the flight needs and read "
                        "them back before arming (ArduPilot: GUID_OPTIONS bit 3, thrust as thrust), "
                        "and put them back after the flight; without it the flight stops naming "
                        "the parameter to set")
    p.add_argument("--truth", choices=("auto", "off"), default="auto",
                   help="the simulator's ground truth (HIL_STATE_QUATERNION: PX4 SIH, the bundled "
                        "vehicle) beside the estimate in flight.csv and the metrics, never in the "
                        "loop; auto (default): ask for it and use it if it comes; off: neither")
    p.add_argument("--quiet", action="store_true", help="no progress notices on stderr")
    p.set_defaults(func=run)
    return p


class _Formatter(__import__("argparse").RawDescriptionHelpFormatter):
    pass


def build_config(args, *, notice=None, status=None):
    """Arguments -> FlyConfig (raises ConfigError on bad input: exit status 2)."""
    from dataclasses import replace
    from quadlink.base.config import ConfigError, check_output_dir, suggest
    from quadlink.companion.offboard import FlyConfig
    from quadlink.offline.scenarios import load_scenario, load_vehicle, model_from_vehicle, vehicle_file
    from quadlink.base.trajectories import TRAJECTORIES, make_trajectory
    from quadlink.base.gains import load_gains
    from quadlink.mavlink.link import BadUrl, parse_url
    try:
        parse_url(args.connect)
    except BadUrl as e:
        raise ConfigError(str(e)) from None
    load_gains(args.controller, args.gains, switch=args.switch)  # validate before connecting
    scn = None
    if args.scenario:
        scn = load_scenario(args.scenario)
        traj, traj_name = scn.trajectory, f"scenario {scn.name}"
        model = scn.model
        duration = scn.timing.duration_s
        steady_from = scn.timing.steady_from_s
    else:
        name = args.trajectory or "helix"
        if name not in TRAJECTORIES:
            raise ConfigError(f"--trajectory: unknown trajectory {name!r}{suggest(name, TRAJECTORIES)}")
        traj, traj_name = make_trajectory(name), name
        model = model_from_vehicle(load_vehicle())
        duration, steady_from = 30.0, DEFAULT_STEADY_FROM_S
    prof = None
    if getattr(args, "profile", None):
        from quadlink.ident.profile import load_profile
        prof = load_profile(args.profile)
        from quadlink.companion.identify import profile_fly_options
        popts = profile_fly_options(prof, model, args.setpoint, args.profile)
        model = popts.pop("model")
        if args.vehicle:  # an explicit --vehicle is what the laws are told, not the profile's drag
            model = replace(model_from_vehicle(load_vehicle(vehicle_file(args.vehicle), base=load_vehicle())),
                            rotor_limits=model.rotor_limits)
    elif args.vehicle:
        model = model_from_vehicle(load_vehicle(vehicle_file(args.vehicle), base=load_vehicle()))
    if args.no_rotor_limits:
        if args.setpoint == "torque":
            raise ConfigError("--no-rotor-limits: under --setpoint torque the companion's moments "
                              "are the ones the rotors must give; drop --no-rotor-limits or send "
                              "rates or attitude")
        model = replace(model, rotor_limits=False)
    default_steady = steady_from
    if args.duration is not None:
        duration = args.duration
    steady_from = steady_window(duration, steady_from)
    if steady_from != default_steady and notice is not None:
        notice(f"steady window: t >= {steady_from:g} s of the {duration:g} s flown (the default, "
               f"t >= {default_steady:g} s, needs --duration {2 * default_steady:g} or more); the "
               f"steady figures are over it")
    signing_key = None
    if args.signing_key:
        from quadlink.mavlink.signing import load_key
        signing_key = load_key(args.signing_key)
    log_dir = Path(args.log) if args.log else Path("quadlink-logs") / time.strftime("fly-%Y%m%d-%H%M%S")
    check_output_dir(log_dir, "--log")  # a bad directory fails here (exit 2), not once connected
    from quadlink.companion.hover import HoverLearnConfig
    from quadlink.companion.predict import PredictConfig
    pc = PredictConfig() if prof is None else popts.pop("predict")
    for opt, val, field in (("--rate-loop-delay", args.rate_loop_delay, "extra_s"),
                            ("--rate-loop-tau", args.rate_loop_tau, "rate_tau_s"),
                            ("--position-delay", args.position_delay, "position_extra_s")):
        if val is not None:
            if not (math.isfinite(val) and 0.0 <= val <= 0.5):
                raise ConfigError(f"{opt}: {val!r} is not a time in [0, 0.5] s: give the autopilot's "
                                  f"measured {'time constant' if field == 'rate_tau_s' else 'delay'} "
                                  f"in seconds (docs/autopilots.md)")
            pc = replace(pc, **{field: val})
    vfp = args.velocity_from_position
    if vfp is None:
        vfp = popts.pop("velocity_from_position_s") if prof is not None else 0.0
    ki = args.track_integral
    if ki is None:
        ki = popts.pop("track_integral_per_s") if prof is not None else 0.0
    if not (math.isfinite(vfp) and 0.0 <= vfp <= 60.0):
        raise ConfigError(f"--velocity-from-position: {vfp!r} is not a time constant in [0, 60] s "
                          f"(0 turns it off)")
    law = None  # the profile's gains for the law, unless --gains names others
    if prof is not None and not args.gains:
        from quadlink.companion.identify import law_for
        law = law_for(prof, args.controller, model, args.switch)
    # never predict beyond the dead time told plus the link's own (at most the default again)
    pc = replace(pc, max_horizon_s=pc.max_horizon_s + pc.extra_s)
    try:
        return FlyConfig(trajectory=traj, trajectory_name=traj_name, model=model, url=args.connect,
                         controller=args.controller, scenario=scn, setpoint=args.setpoint,
                         rate_hz=args.rate, duration_s=duration,
                         steady_from_s=steady_from,
                         takeoff_alt_m=args.takeoff_alt, hold_s=args.hold, log_dir=log_dir,
                         connect_timeout_s=args.connect_timeout, preflight_timeout_s=args.preflight_timeout,
                         signing_key=signing_key,
                         switch=args.switch, gains_path=args.gains,
                         use_lockstep=not args.no_lockstep, allow_param_write=args.allow_param_write,
                         notice=notice, status=status,
                         max_error_m=args.max_error, predict=pc,
                         hover_learn=HoverLearnConfig(enabled=args.learn_hover),
                         velocity_from_position_s=vfp, track_integral_per_s=ki,
                         truth=args.truth, controller_obj=law,
                         **({} if prof is None else
                                                {k: v for k, v in popts.items() if k in PROFILE_ONLY}))
    except ValueError as e:
        raise ConfigError(str(e)) from None


def steady_window(duration_s: float, default_from_s: float) -> float:
    """Where the steady window starts for a flight of `duration_s`: the default, or half the
    flight when that is shorter than twice the default. Raises ConfigError (the scenarios' and
    sweeps' own timing check) on a duration that is not a positive number of seconds."""
    from quadlink.base.timing import check_timing
    steady = min(default_from_s, 0.5 * duration_s) if math.isfinite(duration_s) else default_from_s
    check_timing(duration_s, steady,
                 where=lambda key: "--duration" if key == "duration_s" else f"steady window ({key})")
    return steady


class Console:
    """Notices as lines on stderr; on a terminal, one status line rewritten in place."""

    def __init__(self, quiet: bool = False, stream=None):
        self.quiet = quiet
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()
        self._line = False
        self._t0 = time.monotonic()
        self._plain_span = None  # which 5 s of flight the last plain progress line was in

    def notice(self, text: str, level: str = "info") -> None:
        if self.quiet and level == "info":
            return
        self._clear()
        tag = {"info": "", "warn": "warning: ", "error": "error: "}[level]
        print(f"[{time.monotonic() - self._t0:7.2f}] {tag}{text}", file=self.stream, flush=True)

    def status(self, s: dict) -> None:
        if self.quiet:
            return
        if not self.tty:
            # No line to rewrite in a log: one plain line in each 5 s of flight instead (flight
            # time: simulated in lockstep; the flight calls at least once in each), so a long
            # track is not silence.
            from quadlink.companion.report import STATUS_EVERY_S
            span = math.floor(s["t_s"] / STATUS_EVERY_S)
            if span == self._plain_span:
                return
            self._plain_span = span
            self.notice("progress: " + "  ".join(" ".join(p.split()) for p in self._parts(s)))
            return
        print("\r" + "  ".join(self._parts(s))[:150].ljust(150), end="", file=self.stream, flush=True)
        self._line = True

    @staticmethod
    def _parts(s: dict) -> list[str]:
        parts = [f"{s['phase']:<16}", f"mode {s['mode']:<12}", f"alt {s['alt_m']:5.2f} m"]
        if s.get("tau_s") is not None:
            parts.append(f"t {min(s['tau_s'], s['duration_s']):5.1f}/{s['duration_s']:g} s")
        if s.get("err_m") is not None:
            parts.append(f"err {100 * s['err_m']:6.2f} cm")
        if s.get("late_p99_ms") is not None:
            parts.append(f"late p99 {s['late_p99_ms']:.2f} ms, {s['misses']} missed")
        if s.get("realtime_factor"):
            parts.append(f"lockstep {s['realtime_factor']:.0f}x real time")
        return parts

    def _clear(self) -> None:
        if self._line:
            print("\r" + " " * 150 + "\r", end="", file=self.stream)
            self._line = False

    def done(self) -> None:
        self._clear()


def run(args) -> int:
    from quadlink.mavlink.link import ConnectError
    from quadlink.companion.mission import UnsupportedAutopilot
    from quadlink.companion.offboard import fly
    con = Console(quiet=args.quiet)
    cfg = build_config(args, notice=con.notice, status=con.status)
    try:
        res = fly(cfg)
    except ConnectError as e:
        con.done()
        print(f"quadlink fly: cannot connect: {e}", file=sys.stderr)
        return EXIT_CONNECT_FAILED
    except UnsupportedAutopilot as e:
        con.done()
        print(f"quadlink fly: {e}", file=sys.stderr)
        return EXIT_CONNECT_FAILED
    con.done()
    report(res, cfg, args)
    return res.exit_code


def report(res, cfg, args, out=None) -> None:
    from quadlink.offline.report import table
    out = out or sys.stdout
    if args.plot and res.log is not None and res.log_dir is not None:
        from quadlink.cli.plot import plot_dir
        figs = plot_dir(res.log_dir)
        res.figures = figs
    if args.json:
        obj = res.metrics if res.metrics is not None else {
            "controller": cfg.controller, "scenario": cfg.scenario.name if cfg.scenario else cfg.trajectory_name,
            "flight": {"outcome": res.outcome.name.lower(), "exit_code": res.exit_code, "reason": res.reason,
                       "autopilot": res.autopilot, "loop": res.loop, "link": res.link}}
        print(json.dumps(obj, default=_json_default), file=out)
        return
    if res.metrics is not None:
        from quadlink.offline.report import sent_note, truth_note
        print(table([res.metrics]), file=out)
        for note in (sent_note(res.metrics), truth_note(res.metrics)):
            if note:
                print(note, file=out)
        default = cfg.scenario.timing.steady_from_s if cfg.scenario is not None else DEFAULT_STEADY_FROM_S
        if cfg.steady_from_s != default:
            print(f"steady window: t >= {cfg.steady_from_s:g} s (default {default:g} s: --duration "
                  f"{cfg.duration_s:g} is shorter than {2 * default:g})", file=out)
    ap = res.autopilot
    if ap is not None:
        print(f"autopilot: {ap['profile']} {ap['version'] or '(version not reported)'}, system "
              f"{ap['system_id']}", file=out)
    print(f"outcome: {res.outcome.name.lower()} (exit {res.exit_code}): {res.reason}", file=out)
    if res.loop.get("ticks"):
        print(loop_line(res.loop), file=out)
    if res.log_dir is not None:
        print(f"log: {res.log_dir}/ (flight.csv, flight.tlog, metrics.json, events.log)", file=out)
    if getattr(res, "figures", None):
        print(f"figures: {Path(res.figures[0]).parent}/", file=out)


def loop_line(loop: dict) -> str:
    def f(v, fmt):
        return "-" if v is None else fmt.format(v)
    if loop.get("lockstep"):
        return (f"loop: lockstep at {loop['rate_hz']:g} Hz, {loop.get('ticks', 0)} steps, "
                f"{f(loop.get('sim_s'), '{:.1f}')} s simulated at "
                f"{f(loop.get('realtime_factor'), '{:.1f}')}x real time")
    return (f"loop: {f(loop.get('achieved_hz'), '{:.1f}')} Hz achieved of {loop['rate_hz']:g}, "
            f"{loop.get('deadline_misses', 0)} deadlines missed, lateness p50 "
            f"{f(loop.get('lateness_p50_ms'), '{:.3f}')} / p99 {f(loop.get('lateness_p99_ms'), '{:.3f}')} / "
            f"max {f(loop.get('lateness_max_ms'), '{:.2f}')} ms, period jitter "
            f"{f(loop.get('jitter_ms'), '{:.3f}')} ms, {loop.get('stale_ticks', 0)} stale ticks")


def _json_default(o):
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return str(o)
