"""`quadlink` command line: a thin dispatcher. Each subcommand lives in quadlink/cli/<name>.py
with `add_parser(subparsers)` that sets `func(args) -> exit status`."""
from __future__ import annotations

import argparse
import importlib
import os
import sys

os.environ.setdefault("MAVLINK20", "1")  # before any pymavlink import: signing needs MAVLink 2

SUBCOMMANDS = ("demo", "simulate", "compare", "sim", "fly", "identify", "plot", "relay", "keygen", "bench",
               "sweep", "score")

EXIT_OK = 0
EXIT_USAGE = 2


def build_parser(only: tuple[str, ...] | None = None) -> argparse.ArgumentParser:
    """The whole command line, or only the subcommands `only` (a command imports its own
    module, not those of the nine others: `fly`'s alone pulls in pymavlink and the mission)."""
    from quadlink import __version__
    p = argparse.ArgumentParser(
        prog="quadlink",
        description="Fly the paper's nonlinear quadrotor controllers offline, against the "
                    "bundled MAVLink vehicle, PX4, or ArduPilot.")
    p.add_argument("--version", action="version", version=f"quadlink {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    for name in only or SUBCOMMANDS:
        try:
            mod = importlib.import_module(f"quadlink.cli.{name}")
        except ModuleNotFoundError as e:
            if e.name == f"quadlink.cli.{name}":
                continue
            raise
        mod.add_parser(sub)
    return p


def main(argv=None) -> int:
    from quadlink.base.config import ConfigError
    argv = sys.argv[1:] if argv is None else list(argv)
    first = argv[0] if argv else None  # (options before the command: the whole parser)
    try:
        # imports the command's module (all of them without one): long enough for a Ctrl-C
        parser = build_parser((first,) if first in SUBCOMMANDS else None)
    except KeyboardInterrupt:
        print("quadlink: interrupted", file=sys.stderr)
        return 130
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_USAGE
    try:
        return int(args.func(args) or 0)
    except ConfigError as e:
        print(f"quadlink {args.command}: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"quadlink {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
