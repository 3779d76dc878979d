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
import traceback

os.environ.setdefault("MAVLINK20", "1")

from . import engine_parts  # noqa: E402
from . import offline  # noqa: E402
from . import startup  # noqa: E402
from . import sweep  # noqa: E402
from . import twin  # noqa: E402
from . import vehicle  # noqa: E402
from .core import table  # noqa: E402


def sections():
    out = (list(offline.SECTIONS) + list(startup.SECTIONS) + list(engine_parts.SECTIONS) + list(vehicle.SECTIONS)
           + list(sweep.SECTIONS) + list(twin.SECTIONS))
    import importlib.util
    if importlib.util.find_spec("benchmarks.network") is not None:
        from . import network
        out += list(network.SECTIONS)
    return out


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--quick", action="store_true", help="CI-sized run (under 2 minutes)")
    ap.add_argument("--json", metavar="FILE", help="also write the rows as JSON")
    ap.add_argument("--only", nargs="*", default=None, metavar="SECTION",
                    help="run only these sections (function names, e.g. rk4_rows)")
    ap.add_argument("--list", action="store_true", help="list the sections and exit")


def machine_info() -> dict:
    cpu = ""
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), "")
    except OSError:
        pass
    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:
        affinity = os.cpu_count()
    import sysconfig
    return {"python": platform.python_version(), "implementation": platform.python_implementation(),
            "python_build": sysconfig.get_config_var("CONFIG_ARGS") or "",
            "machine": platform.machine(), "cpu": cpu, "cpus": os.cpu_count(),
            "cpus_usable": affinity, "platform": platform.platform(),
            "load_avg_1min_at_start": os.getloadavg()[0] if hasattr(os, "getloadavg") else None}


def run(args) -> int:
    secs = sections()
    if args.list:
        print("\n".join(s.__name__ for s in secs))
        return 0
    if args.only:
        unknown = sorted(set(args.only) - {s.__name__ for s in secs})
        if unknown:
            print(f"unknown section(s) {unknown}; valid: {', '.join(s.__name__ for s in secs)}",
                  file=sys.stderr)
            return 2
    rows, crashed = [], []
    machine = machine_info()
    machine.update(quick=args.quick, command="python -m benchmarks" + (" --quick" if args.quick else ""))
    t0 = time.perf_counter()

    def write_json():
        if args.json:
            with open(args.json, "w") as f:
                json.dump({"machine": machine, "rows": [r.to_json() for r in rows],
                           "crashed_sections": crashed}, f, indent=1)

    for sec in secs:
        if args.only and sec.__name__ not in args.only:
            continue
        print(f"[bench] {sec.__name__} ...", file=sys.stderr, flush=True)
        t_sec = time.perf_counter()
        try:
            rows += sec(args.quick)
        except Exception:  # a crash fails the run, but not before the other sections ran
            crashed.append(sec.__name__)
            traceback.print_exc()
            print(f"[bench] {sec.__name__} CRASHED", file=sys.stderr, flush=True)
            continue
        finally:
            machine["total_s"] = time.perf_counter() - t0
            write_json()  # after every section: a long run keeps what it measured
        print(f"[bench] {sec.__name__} done in {time.perf_counter() - t_sec:.1f} s",
              file=sys.stderr, flush=True)
    print(table(rows))
    print(f"\nmachine: {machine['platform']}, {machine['cpu']}, {machine['cpus']} CPUs, "
          f"{machine['implementation']} {machine['python']}; total {machine['total_s']:.1f} s")
    if crashed:
        print(f"crashed sections: {', '.join(crashed)}", file=sys.stderr)
        return 1
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(ap)
    return run(ap.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
