"""python -m benchmarks [--quick] [--json FILE] [--only SECTION ...]

Prints one table; each row is a figure, its median and spread over repeats, the reference
measured in the same run, and the ratio. Never fails on a slow machine: only on a crash.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

os.environ.setdefault("MAVLINK20", "1")

from . import offline  # noqa: E402
from .core import table  # noqa: E402


def sections():
    out = list(offline.SECTIONS)
    import importlib.util
    if importlib.util.find_spec("benchmarks.network") is not None:
        from . import network
        out += list(network.SECTIONS)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="CI-sized run (under 2 minutes)")
    ap.add_argument("--json", metavar="FILE", help="also write the rows as JSON")
    ap.add_argument("--only", nargs="*", default=None, metavar="SECTION",
                    help="run only these sections (function names, e.g. rk4_rows)")
    args = ap.parse_args(argv)
    rows = []
    t0 = time.perf_counter()
    for sec in sections():
        if args.only and sec.__name__ not in args.only:
            continue
        print(f"[bench] {sec.__name__} ...", file=sys.stderr, flush=True)
        rows += sec(args.quick)
    machine = {"python": platform.python_version(), "machine": platform.machine(),
               "cpus": os.cpu_count(), "platform": platform.platform(),
               "quick": args.quick, "total_s": time.perf_counter() - t0}
    print(table(rows))
    print(f"\nmachine: {machine['platform']}, {machine['cpus']} CPUs, Python {machine['python']}; "
          f"total {machine['total_s']:.1f} s")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"machine": machine, "rows": [r.to_json() for r in rows]}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
