"""`quadlink identify`: learn the vehicle in one short flight and write its profile, which
`quadlink fly --profile FILE` then flies with (docs/identify.md).

The mission and the fits are in quadlink.companion.identify; this module turns arguments into
the flight's configuration and the result into lines, a profile file and an exit status.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from quadlink.companion.mission import EXIT_CONNECT_FAILED
from quadlink.companion.missionconfig import TAKEOFF_ALT_M



def add_parser(sub):
    p = sub.add_parser(
        "identify", help="learn a vehicle in one short flight and write its profile (fly --profile)",
        description="Fly one short identification mission (preflight, take-off, excitation around a "
                    "held hover in offboard at rate setpoints, constant-velocity legs, hold, land, "
                    "disarm; about a minute in offboard, within 2.5 m of the start), fit the "
                    "vehicle's hover thrust, rate loop, drag and estimate, and write them with the "
                    "loop options that follow as a profile. A fit that is not trustworthy is refused "
                    "with its reason and nothing is written (exit 9). Ctrl-C hands the vehicle to hold "
                    "and lands it.",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--connect", default="udpin:0.0.0.0:14540", metavar="URL",
                   help="as `quadlink fly --connect` (default udpin:0.0.0.0:14540)")
    p.add_argument("--out", required=True, metavar="FILE.toml", help="the profile to write")
    p.add_argument("--controller", default="pid",
                   help="the law that holds the hover under the excitation (default pid: integral "
                        "action, no model to get wrong before the model is known)")
    p.add_argument("--gains", default="identify", metavar="NAME|FILE",
                   help="the hover law's gains (default identify: configs/gains/identify.toml, slow "
                        "enough for a rate loop of up to ~200 ms)")
    p.add_argument("--rate", type=float, default=100.0, metavar="HZ", help="setpoint rate (default 100)")
    p.add_argument("--takeoff-alt", type=float, default=TAKEOFF_ALT_M, metavar="M",
                   help=f"take-off altitude above home (default {TAKEOFF_ALT_M:g} m)")
    p.add_argument("--log", default=None, metavar="DIR", help="log directory (default ./quadlink-logs/identify-<time>)")
    p.add_argument("--signing-key", default=None, metavar="FILE", help="as `quadlink fly --signing-key`")
    p.add_argument("--connect-timeout", type=float, default=5.0, metavar="S")
    p.add_argument("--preflight-timeout", type=float, default=90.0, metavar="S")
    p.add_argument("--allow-param-write", action="store_true", help="as `quadlink fly --allow-param-write`")
    p.add_argument("--no-lockstep", action="store_true", help="fly in real time even if the vehicle offers lockstep")
    p.add_argument("--quiet", action="store_true", help="no progress notices on stderr")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    import time
    from quadlink.base.config import ConfigError, check_output_dir
    from quadlink.cli.fly import Console
    from quadlink.companion.identify import identify_config, run_identify
    from quadlink.companion.mission import UnsupportedAutopilot
    from quadlink.companion.offboard import FlyConfig
    from quadlink.base.gains import build_controller
    from quadlink.base.trajectories import Hover
    from quadlink.ident.profile import write_profile
    from quadlink.mavlink.link import BadUrl, ConnectError, parse_url
    from quadlink.offline.scenarios import load_vehicle, model_from_vehicle
    out = Path(args.out)
    if out.suffix != ".toml":
        raise ConfigError(f"--out {out}: a profile is a .toml file; give FILE.toml")
    check_output_dir(out.parent if str(out.parent) else Path("."), "--out")
    try:
        parse_url(args.connect)
    except BadUrl as e:
        raise ConfigError(str(e)) from None
    log_dir = Path(args.log) if args.log else Path("quadlink-logs") / time.strftime("identify-%Y%m%d-%H%M%S")
    check_output_dir(log_dir, "--log")
    signing_key = None
    if args.signing_key:
        from quadlink.mavlink.signing import load_key
        signing_key = load_key(args.signing_key)
    model = model_from_vehicle(load_vehicle())
    try:
        law = build_controller(args.controller, model, path=args.gains)
    except ValueError as e:
        raise ConfigError(f"--controller: {e}") from None
    con = Console(quiet=args.quiet)
    try:
        base = FlyConfig(trajectory=Hover(), trajectory_name="identification", model=model, url=args.connect,
                         controller=args.controller, rate_hz=args.rate, takeoff_alt_m=args.takeoff_alt,
                         hold_s=1.0, log_dir=log_dir, connect_timeout_s=args.connect_timeout,
                         preflight_timeout_s=args.preflight_timeout, signing_key=signing_key,
                         use_lockstep=not args.no_lockstep, allow_param_write=args.allow_param_write,
                         notice=con.notice, status=con.status)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    cfg, plan, guard = identify_config(base, law)
    con.notice(f"identification: {plan.duration_s:.0f} s in offboard, rate and thrust pulses then "
               f"legs of +-{plan.max_offset_m():g} m; geofence {guard.fence_m:g} m around the start")
    try:
        res = run_identify(cfg, plan, guard)
    except (ConnectError, UnsupportedAutopilot) as e:
        con.done()
        print(f"quadlink identify: cannot connect: {e}", file=sys.stderr)
        return EXIT_CONNECT_FAILED
    con.done()
    for line in summary(res):
        print(line)
    if res.profile is None:
        for why in res.refused:
            print(f"refused: {why}", file=sys.stderr)
        print(f"quadlink identify: no profile written ({out})", file=sys.stderr)
        return res.exit_code
    write_profile(res.profile, out, header=(f"quadlink identify --connect {args.connect}: vehicle profile\n"
                                            f"fly with it: quadlink fly --connect {args.connect} --profile {out}"))
    print(f"profile: {out} (fly with it: quadlink fly --connect {args.connect} --profile {out})")
    return 0


def summary(res) -> list[str]:
    """One line per fitted quantity, with its quality."""
    lines = [f"outcome: {res.flight.outcome.name.lower()} (exit {res.flight.exit_code}): {res.flight.reason}"]
    f = res.fits
    if not f:
        return lines
    for axis in ("roll", "pitch", "yaw"):
        if axis in f:
            a = f[axis]
            lag = f"{1e3 * a.tau_s:.1f} ms" + (f" + {1e3 * a.tau2_s:.1f} ms" if a.order == 2 else "")
            lines.append(f"{axis:>6} rate loop: delay {1e3 * a.delay_s:.0f} ms, lag {lag}, gain {a.gain:.3f} "
                         f"(R^2 {a.quality.r2:.4f}, nrmse {a.quality.nrmse:.3f}, {a.quality.samples} samples)")
    if "thrust" in f:
        t = f["thrust"]
        q = t.lag.quality
        lines.append(f"thrust: hover {t.hover_thrust:.4f}, {t.accel_gain_m_s2:.2f} m/s^2 per unit, delay "
                     f"{1e3 * t.lag.delay_s:.0f} ms, lag {1e3 * t.lag.lag_s:.1f} ms (R^2 {q.r2:.4f}, {q.samples} samples)")
    for ax, d in f.get("drag", {}).items():
        if hasattr(d, "per_s"):
            lines.append(f"  drag {ax}: kf/m {d.per_s:.4g} 1/s at {d.speed_m_s:.2f} m/s RMS, steady push "
                         f"{d.bias_m_s2:+.3g} m/s^2 (R^2 {d.quality.r2:.3f}, {d.quality.samples} samples)")
    if "estimate" in f:
        e = f["estimate"]
        lines.append(f"estimate: velocity lag {1e3 * e.velocity_lag_s:+.0f} ms, disagreement {e.velocity_rms_m_s:.3f} m/s "
                     f"({e.velocity_slow_m_s:.3f} slower than 1 s); wander {1e3 * e.wander_rms_m:.1f} mm RMS "
                     f"(vs {e.source}; <0.1 / 0.1-1 / 1-10 Hz: "
                     + " / ".join(f"{1e3 * b:.1f}" for b in e.wander_bands_m) + " mm)")
    lines.append(f"furthest from the start: {res.max_distance_m:.2f} m")
    return lines
