"""The flags of `quadlink fly` and `quadlink identify` that override one value of the flight's
nested config (quadlink.companion.flyconfig; docs/companion.md): declared with their section
and key, no default of their own, and merged over a --config file. Light to import: the
config's dataclasses are read only when help is printed or a config is built."""
from __future__ import annotations

import argparse


def config_flag(p, flag, section, key, help, **kw):
    """A flag that overrides the flight config's `section.key` (quadlink.companion.flyconfig).
    Its default is None (not given: the merged config's value stands); "{default}" in its help
    is the dataclass's default. The parser's `config_flags` lists them (flag_overlay)."""
    kw.setdefault("default", None)
    a = p.add_argument(flag, help=help, **kw)
    a.config_target = (section, key)
    p.set_defaults(config_flags={**(p.get_default("config_flags") or {}), a.dest: (flag, section, key)})
    return a


class Formatter(argparse.RawDescriptionHelpFormatter):
    """Fills "{default}" in a config flag's help with its dataclass default."""

    def _expand_help(self, action):
        text = super()._expand_help(action)
        if "{default}" in text:  # read from the dataclass only when help is printed
            from quadlink.companion.flyconfig import section_default
            d = section_default(*action.config_target)
            text = text.replace("{default}", f"{d:g}" if isinstance(d, float) else str(d))
        return text


def flag_overlay(args) -> list[tuple[str, str, str, object]]:
    """The flags given, as (flag, section, key, value), in the order of the parser."""
    out = []
    for dest, (flag, section, key) in getattr(args, "config_flags", {}).items():
        v = getattr(args, dest, None)
        if v is None:
            continue
        if key == "signing_key":
            from quadlink.mavlink.signing import load_key
            v = load_key(v)
        out.append((flag, section, key, v))
    return out


def apply_overrides(cfg, file_values: dict, path, flags: list):
    """`cfg` <- a --config file's values <- the flags given (flag_overlay), each checked; a
    ConfigError names the file's key and line, or the flag."""
    from quadlink.base.config import ConfigError
    from quadlink.companion.flyconfig import overlay
    if file_values:
        cfg = overlay(cfg, file_values, path=path)
    for flag, section, key, value in flags:  # one at a time: an error names its flag
        try:
            cfg = overlay(cfg, {section: {key: value}})
        except ValueError as e:
            raise ConfigError(f"{flag}: {e}") from None
    return cfg


def check_url(url: str) -> None:
    from quadlink.base.config import ConfigError
    from quadlink.mavlink.link import BadUrl, parse_url
    try:
        parse_url(url)
    except BadUrl as e:
        raise ConfigError(f"--connect (link.url): {e}") from None
