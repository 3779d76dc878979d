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
from quadlink.cli.flyflags import Formatter as _Formatter
from quadlink.cli.flyflags import apply_overrides, check_url, config_flag, flag_overlay
from quadlink.companion.mission import EXIT_CODES, EXIT_CONNECT_FAILED

DEFAULT_STEADY_FROM_S = 10.0  # without a scenario: the paper's steady window, t >= 10 s

EPILOG = """\
configuration (docs/companion.md): every value has one default, in the dataclasses of
quadlink.companion.flyconfig; then, each replacing only what it names,
  defaults (the scenario's duration) <- --profile FILE <- --config FILE <- the flags given.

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
  quadlink fly --connect tcp:127.0.0.1:5760 --allow-param-write --profile arducopter-sitl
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
    config_flag(p, "--connect", "link", "url", metavar="URL",
         help="udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or a serial DEVICE,BAUD "
              "(default {default}, where PX4 SITL and `quadlink sim` send; "
              "ArduPilot SITL: tcp:127.0.0.1:5760 or udpin:0.0.0.0:14550)")
    config_flag(p, "--controller", "law", "controller", help=f"{', '.join(controller_names())} (default {{default}})")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--trajectory", default=None,
                     help="hover, step, circle, helix or figure8 (default helix), anchored where the "
                          "vehicle is when offboard starts")
    src.add_argument("--scenario", default=None,
                     help="a scenario of configs/scenarios (its trajectory, duration and steady window; "
                          "start the bundled vehicle with the same --scenario for its truth)")
    config_flag(p, "--setpoint", "mission", "setpoint", choices=("rates", "attitude", "torque", "position"),
         help="setpoint level (default {default}; torque: bundled vehicle only; position: the "
              "autopilot's own position controller flies the reference, the baseline)")
    config_flag(p, "--rate", "mission", "rate_hz", type=float, metavar="HZ",
         help="setpoint rate, 10-500 Hz (default {default}; lockstep needs 1000/N)")
    config_flag(p, "--duration", "mission", "duration_s", type=float, metavar="S",
         help="seconds of trajectory in offboard (default: the scenario's, else {default})")
    config_flag(p, "--takeoff-alt", "mission", "takeoff_alt_m", type=float, metavar="M",
         help="takeoff altitude above home (default {default} m)")
    config_flag(p, "--hold", "mission", "hold_s", type=float, metavar="S",
         help="seconds in hold after the trajectory, before landing (default {default})")
    config_flag(p, "--log", "log", "dir", metavar="DIR",
         help="log directory: flight.csv, flight.tlog (all MAVLink traffic), metrics.json, "
              "events.log (default {default}, strftime fields filled)")
    p.add_argument("--plot", action="store_true", help="write the figures of `compare` into LOG_DIR/figures")
    p.add_argument("--json", action="store_true", help="print the metrics as one JSON object (as `simulate --json`)")
    config_flag(p, "--signing-key", "link", "signing_key", metavar="FILE",
         help="sign outgoing MAVLink 2 frames with this key (see `quadlink keygen`) and "
              "accept only signed frames")
    config_flag(p, "--connect-timeout", "link", "connect_timeout_s", type=float, metavar="S",
         help="seconds to wait for the autopilot's heartbeat (default {default})")
    config_flag(p, "--preflight-timeout", "mission", "preflight_timeout_s", type=float, metavar="S",
         help="seconds to wait for the autopilot to be ready to arm: attitude and position "
              "estimates, its pre-arm checks, its version (default {default}: a cold EKF takes "
              "30-40 s); progress every 5 s says what is still missing")
    config_flag(p, "--switch", "law", "switch", choices=("tanh", "sign"), help="sliding-mode switch (absmc, absmc-ext)")
    config_flag(p, "--gains", "law", "gains", metavar="NAME|FILE",
         help="controller gains: a TOML in the format of configs/controllers.toml (the keys it leaves "
              "out keep those defaults), or a name in configs/gains (autopilot: absmc-bias's bias "
              "rate for a real autopilot's rate loop); default: a profile's, else configs/controllers.toml")
    p.add_argument("--vehicle", default=None, metavar="FILE",
                   help="what the controllers are told about the vehicle, instead of the paper's (or a "
                        "profile's drag): a TOML in the format of configs/vehicle.toml whose [vehicle] "
                        "keys replace those defaults (e.g. only the drag: kfx_n_s_m = rho * mass_kg "
                        "from an absmc-ext flight's rho estimates; docs/autopilots.md); a vehicle "
                        "`quadlink identify` flew is told with --profile")
    p.add_argument("--profile", default=None, metavar="NAME|FILE",
                   help="fly with everything a vehicle profile from `quadlink identify` holds: the "
                        "hover thrust, the drag the laws are told, the rate loop's delay and lag for "
                        "the latency compensation, the estimate's options, the rate limit and the "
                        "laws' gains; a flag or --config overrides its one value; NAME: "
                        "configs/profiles/NAME.toml (docs/identify.md)")
    p.add_argument("--config", default=None, metavar="FILE",
                   help="a fly config TOML: tables [link] [mission] [law] [compensation] [predict] "
                        "[hover_learn] [log] naming only the values they replace (docs/companion.md)")
    config_flag(p, "--no-lockstep", "mission", "want_lockstep", action="store_const", const=False,
         help="fly in real time even if the vehicle offers lockstep")
    config_flag(p, "--rate-loop-delay", "predict", "extra_s", type=float, metavar="S",
         help="the autopilot's rate loop as dead time [s] the latency compensation "
              "predicts over, besides the link's (default {default}; a profile's is measured)")
    config_flag(p, "--rate-loop-tau", "predict", "rate_tau_s", type=float, metavar="S",
         help="the autopilot's rate loop as a first-order lag [s] (default {default})")
    config_flag(p, "--position-delay", "predict", "position_extra_s", type=float, metavar="S",
         help="the autopilot's position estimate's own delay [s]: the position and "
              "velocity are predicted this much further (default {default})")
    config_flag(p, "--learn-hover", "hover_learn", "enabled", action="store_const", const=True,
         help="learn the hover thrust in flight from the climb the collective gives, "
              "instead of believing the autopilot's parameter (MPC_THR_HOVER, "
              "MOT_THST_HOVER) throughout")
    config_flag(p, "--velocity-from-position", "compensation", "velocity_from_position_s", type=float, metavar="TAU",
         help="take the velocity's slow part (time constant TAU s) from the autopilot's "
              "position estimate, where its velocity estimate disagrees with it (default "
              "{default}: off; docs/autopilots.md)")
    config_flag(p, "--no-rotor-limits", "compensation", "rotor_limits", action="store_const", const=False,
         help="the autopilot allocates (rate or attitude setpoints) and its rotors are not "
              "the model's: their range neither cuts the laws' yaw moment nor counts as "
              "saturation (which freezes the adaptation); thrust and tilt limits still do")
    config_flag(p, "--track-integral", "compensation", "track_integral_per_s", type=float, metavar="KI",
         help="an integral loop around the law [1/s]: it is given the reference shifted "
              "until the vehicle sits on it, for a steady push it has no term for (wind; "
              "0.5 suits the bundled gains; default {default}: off; docs/autopilots.md)")
    config_flag(p, "--max-error", "mission", "max_error_m", type=float, metavar="M",
         help="abort to hold and land (exit 7) when the tracking error exceeds this "
              "(default {default} m, where a flight counts as diverged)")
    config_flag(p, "--allow-param-write", "mission", "allow_param_write", action="store_const", const=True,
         help="let the companion set the autopilot parameters the flight needs and read "
              "them back before arming (ArduPilot: GUID_OPTIONS bit 3, thrust as thrust), "
              "and put them back after the flight; without it the flight stops naming "
              "the parameter to set")
    config_flag(p, "--truth", "log", "truth", choices=("auto", "off"),
         help="the simulator's ground truth (HIL_STATE_QUATERNION: PX4 SIH, the bundled "
              "vehicle) beside the estimate in flight.csv and the metrics, never in the "
              "loop; auto (default): ask for it and use it if it comes; off: neither")
    p.add_argument("--quiet", action="store_true", help="no progress notices on stderr")
    p.set_defaults(func=run)
    return p


def build_config(args, *, notice=None, status=None):
    """Arguments -> FlyConfig: defaults <- profile <- --config file <- flags (raises ConfigError
    on bad input, naming the flag or the file's key: exit status 2)."""
    from dataclasses import replace
    from quadlink.base.config import ConfigError, check_output_dir, suggest
    from quadlink.companion import flyconfig as fc
    from quadlink.offline.scenarios import load_scenario, load_vehicle, model_from_vehicle, vehicle_file
    from quadlink.base.trajectories import TRAJECTORIES, make_trajectory
    from quadlink.base.gains import load_gains
    flags = flag_overlay(args)
    scn = None
    if args.scenario:
        scn = load_scenario(args.scenario)
        traj, traj_name, model = scn.trajectory, f"scenario {scn.name}", scn.model
        duration, default_steady = scn.timing.duration_s, scn.timing.steady_from_s
    else:
        name = args.trajectory or "helix"
        if name not in TRAJECTORIES:
            raise ConfigError(f"--trajectory: unknown trajectory {name!r}{suggest(name, TRAJECTORIES)}")
        traj, traj_name = make_trajectory(name), name
        model = model_from_vehicle(load_vehicle())
        duration, default_steady = fc.MissionConfig().duration_s, DEFAULT_STEADY_FROM_S
    cfg = fc.FlyConfig(trajectory=traj, trajectory_name=traj_name, model=model, scenario=scn,
                       mission=fc.MissionConfig(duration_s=duration), notice=notice, status=status)
    file_values = fc.load_overlay(args.config) if getattr(args, "config", None) else {}
    prof = None
    if getattr(args, "profile", None):
        from quadlink.ident.profile import load_profile
        prof = load_profile(args.profile)
        setpoint = next((v for _, s, k, v in flags if k == "setpoint"),
                        file_values.get("mission", {}).get("setpoint", cfg.mission.setpoint))
        cfg = fc.overlay(cfg, fc.profile_overlay(prof, setpoint))
        cfg = replace(cfg, profile_autopilot=prof.provenance.autopilot, profile_path=str(args.profile))
        model = fc.profile_model(prof, model)
    cfg = apply_overrides(cfg, file_values, args.config, flags)
    if args.vehicle:  # an explicit --vehicle is what the laws are told, not the profile's drag
        model = model_from_vehicle(load_vehicle(vehicle_file(args.vehicle), base=load_vehicle()))
    check_url(cfg.link.url)
    law = cfg.law
    load_gains(law.controller, law.gains or None, switch=law.switch or None)  # validate before connecting
    steady = steady_window(cfg.mission.duration_s, default_steady)
    if steady != default_steady and notice is not None:
        notice(f"steady window: t >= {steady:g} s of the {cfg.mission.duration_s:g} s flown (the default, "
               f"t >= {default_steady:g} s, needs --duration {2 * default_steady:g} or more); the "
               f"steady figures are over it")
    if cfg.log.path is not None:
        check_output_dir(cfg.log.path, "--log")  # a bad directory fails here (exit 2), not once connected
    try:
        # the model last, so that the merged compensation.rotor_limits decides its rotor limits
        cfg = replace(cfg, model=model, steady_from_s=steady)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    if prof is not None and not law.gains:  # the profile's gains for the law, unless others are named
        from quadlink.companion.identify import law_for
        cfg = replace(cfg, controller_obj=law_for(prof, law.controller, cfg.model, law.switch or None))
    return cfg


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
            "controller": cfg.law.controller, "scenario": cfg.scenario.name if cfg.scenario else cfg.trajectory_name,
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
                  f"{cfg.mission.duration_s:g} is shorter than {2 * default:g})", file=out)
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
