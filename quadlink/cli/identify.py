"""`quadlink identify`: learn the vehicle in one short flight and write its profile, which
`quadlink fly --profile FILE` then flies with (docs/identify.md).

The mission and the fits are in quadlink.companion.identify; this module turns arguments into
the flight's configuration and the result into lines, a profile file and an exit status.
"""
from __future__ import annotations

import sys
from pathlib import Path

from quadlink.cli.flyflags import Formatter, config_flag
from quadlink.companion.mission import EXIT_CONNECT_FAILED

# The identification flight's own values over fly's defaults (under --config and the flags):
# a short hold before landing, and its logs apart from the flights'.
IDENTIFY = {"mission": {"hold_s": 1.0}, "log": {"dir": "quadlink-logs/identify-%Y%m%d-%H%M%S"}}



def add_parser(sub):
    p = sub.add_parser(
        "identify", help="learn a vehicle in one short flight and write its profile (fly --profile)",
        description="Fly one short identification mission (preflight, take-off, excitation around a "
                    "held hover in offboard at rate setpoints, constant-velocity legs, hold, land, "
                    "disarm; about a minute in offboard, within 2.5 m of the start), fit the "
                    "vehicle's hover thrust, rate loop, drag and estimate, and write them with the "
                    "loop options that follow as a profile. A fit that is not trustworthy is refused "
                    "with its reason and nothing is written (exit 9). Ctrl-C hands the vehicle to hold "
                    "and lands it. Its flight is configured as `quadlink fly`'s (docs/companion.md): "
                    "defaults <- identify's own (a 1 s hold) <- --config FILE <- the flags given.",
        formatter_class=Formatter)
    config_flag(p, "--connect", "link", "url", metavar="URL",
                help="as `quadlink fly --connect` (default {default})")
    p.add_argument("--out", required=True, metavar="FILE.toml", help="the profile to write")
    p.add_argument("--controller", default="pid",
                   help="the law that holds the hover under the excitation (default pid: integral "
                        "action, no model to get wrong before the model is known)")
    p.add_argument("--gains", default="identify", metavar="NAME|FILE",
                   help="the hover law's gains (default identify: configs/gains/identify.toml, slow "
                        "enough for a rate loop of up to ~200 ms)")
    p.add_argument("--config", default=None, metavar="FILE",
                   help="a fly config TOML (as `quadlink fly --config`): its [link] [mission] [log] "
                        "values, under the flags; the identification's own choices stand")
    config_flag(p, "--rate", "mission", "rate_hz", type=float, metavar="HZ", help="setpoint rate (default {default})")
    config_flag(p, "--takeoff-alt", "mission", "takeoff_alt_m", type=float, metavar="M",
                help="take-off altitude above home (default {default} m)")
    config_flag(p, "--log", "log", "dir", metavar="DIR",
                help="log directory (default quadlink-logs/identify-<time>)")
    config_flag(p, "--signing-key", "link", "signing_key", metavar="FILE", help="as `quadlink fly --signing-key`")
    config_flag(p, "--connect-timeout", "link", "connect_timeout_s", type=float, metavar="S",
                help="(default {default})")
    config_flag(p, "--preflight-timeout", "mission", "preflight_timeout_s", type=float, metavar="S",
                help="(default {default})")
    config_flag(p, "--allow-param-write", "mission", "allow_param_write", action="store_const", const=True,
                help="as `quadlink fly --allow-param-write`")
    config_flag(p, "--no-lockstep", "mission", "want_lockstep", action="store_const", const=False,
                help="fly in real time even if the vehicle offers lockstep")
    p.add_argument("--quiet", action="store_true", help="no progress notices on stderr")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    from quadlink.base.config import ConfigError, check_output_dir
    from quadlink.cli.fly import Console
    from quadlink.cli.flyflags import apply_overrides, check_url, flag_overlay
    from quadlink.companion.flyconfig import LawConfig, load_overlay, overlay
    from quadlink.companion.identify import identify_config, run_identify
    from quadlink.companion.mission import UnsupportedAutopilot
    from quadlink.companion.offboard import FlyConfig
    from quadlink.base.gains import build_controller
    from quadlink.base.trajectories import Hover
    from quadlink.ident.profile import write_profile
    from quadlink.mavlink.link import ConnectError
    from quadlink.offline.scenarios import load_vehicle, model_from_vehicle
    out = Path(args.out)
    if out.suffix != ".toml":
        raise ConfigError(f"--out {out}: a profile is a .toml file; give FILE.toml")
    check_output_dir(out.parent if str(out.parent) else Path("."), "--out")
    model = model_from_vehicle(load_vehicle())
    con = Console(quiet=args.quiet)
    base = overlay(FlyConfig(trajectory=Hover(), trajectory_name="identification", model=model,
                             law=LawConfig(controller=args.controller, gains=args.gains),
                             notice=con.notice, status=con.status), IDENTIFY)
    file_values = load_overlay(args.config) if args.config else {}
    base = apply_overrides(base, file_values, args.config, flag_overlay(args))
    check_url(base.link.url)
    if base.log.path is not None:
        check_output_dir(base.log.path, "--log")
    try:
        law = build_controller(args.controller, model, path=args.gains)
    except ValueError as e:
        raise ConfigError(f"--controller: {e}") from None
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
    url = cfg.link.url
    write_profile(res.profile, out, header=(f"quadlink identify --connect {url}: vehicle profile\n"
                                            f"fly with it: quadlink fly --connect {url} --profile {out}"))
    print(f"profile: {out} (fly with it: quadlink fly --connect {url} --profile {out})")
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
