"""Connecting to the autopilot and knowing who it is: the link (quadlink.mavlink.link), the
profile chosen from its heartbeat, and the Mission configured from the flight's settings."""
from __future__ import annotations

import math
from dataclasses import replace

from quadlink.companion.messages import Target
from quadlink.companion.mission import Mission
from quadlink.companion.profiles import profile_for
from quadlink.mavlink.link import connect


def connect_autopilot(cfg, tlog, say):
    """(link, identity, the messages heard while connecting); raises what `connect` raises."""
    say(f"connecting to {cfg.link.url} (timeout {cfg.link.connect_timeout_s:g} s)")
    link, ident, early = connect(cfg.link.url, timeout_s=cfg.link.connect_timeout_s, tlog=tlog,
                                 signing_key=cfg.link.signing_key)
    for text, level in link.pop_notices():      # bound to whom; unsigned: not authenticated
        say(text, level)
    if cfg.link.signing_key is not None:
        say("MAVLink 2 signing: outgoing frames signed, unsigned incoming frames ignored "
            "(HEARTBEAT and RADIO_STATUS excepted)")
    return link, ident, early


def mission_for(cfg, ident, endpoint: str, say) -> Mission:
    """The mission for this autopilot (raises UnsupportedAutopilot, or ConfigError for a
    setpoint level it has no input for)."""
    profile = profile_for(ident.autopilot, ident.vehicle_type)
    say(f"autopilot: {ident.autopilot_name} {ident.type_name} (system {ident.sysid}, "
        f"component {ident.compid}) via {endpoint}; profile {profile.name}")
    if cfg.profile_autopilot is not None and cfg.profile_autopilot != profile.name:
        from quadlink.base.config import ConfigError
        raise ConfigError(f"{cfg.profile_path or 'the profile'}: key 'provenance.autopilot': identified on "
                          f"{cfg.profile_autopilot}, but the autopilot connected is {profile.name}: "
                          f"run `quadlink identify` on this autopilot, or fly without --profile")
    if cfg.mission.setpoint == "torque" and not profile.torque_setpoints:
        from quadlink.base.config import ConfigError
        raise ConfigError(f"--setpoint torque: {profile.name} has no SET_ACTUATOR_CONTROL_TARGET "
                          f"input; use --setpoint rates or attitude")
    mc = cfg.mission
    hover_fb = mc.hover_thrust_fallback  # when the autopilot serves none (NaN: the model's)
    if not math.isfinite(hover_fb):
        m = cfg.model
        hover_fb = m.mass_kg * m.g_m_s2 / m.thrust_max_n
    extra = mc.extra_params
    if cfg.read_rate_limits:
        shaping = (profile.rate_shaping_switch,) if profile.rate_shaping_switch else ()
        extra = (*extra, "QL_SP_RATE_MAX", *profile.rate_limit_params, *profile.rate_accel_params, *shaping)
    mc = replace(mc, wait_for_loop=True, hover_thrust_fallback=hover_fb, extra_params=extra)
    return Mission(profile, mc, Target(ident.sysid, ident.compid))


def warn_if_signed(cfg, early, say) -> None:
    if cfg.link.signing_key is None and any(is_signed_frame(m) for m in early):
        say("the autopilot signs its messages (MAVLink 2 signing) and will probably ignore "
            "unsigned commands: give its key with --signing-key FILE", "warn")


def is_signed_frame(msg) -> bool:
    """A MAVLink 2 frame with the signed flag (whether or not we can check the signature)."""
    buf = msg.get_msgbuf()
    return len(buf) > 2 and buf[0] == 0xFD and bool(buf[2] & 0x01)
