"""`quadlink bench`: the benchmark table (the same as `python -m benchmarks`).

The benchmarks are measurements, not part of the installed package: they run from a source
checkout (an editable install finds it beside the package)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _checkout_benchmarks():
    checkout = Path(__file__).resolve().parents[2]
    if (checkout / "benchmarks" / "__main__.py").is_file():
        if str(checkout) not in sys.path:
            sys.path.insert(0, str(checkout))
        from benchmarks.__main__ import add_arguments, run
        return add_arguments, run
    return None


def _not_in_checkout(args) -> int:
    print("quadlink bench: error: the benchmarks run from a source checkout (they are not "
          "installed with the package): clone the repository and run `python -m benchmarks` "
          "there, or `pip install -e .` from it", file=sys.stderr)
    return 2


def add_parser(sub):
    found = _checkout_benchmarks()
    p = sub.add_parser("bench", help="measure every speed figure against its limit",
                       description="Run the benchmarks: one table, each figure beside a reference "
                                   "measured in the same run and its goal. --quick is CI-sized; it "
                                   "fails only on a crash, never on slowness.")
    if found is None:
        # the benchmarks' own flags, accepted so the message below is what the user sees
        p.add_argument("--quick", "--list", action="store_true", help=argparse.SUPPRESS)
        p.add_argument("--json", help=argparse.SUPPRESS)
        p.add_argument("--only", nargs="*", help=argparse.SUPPRESS)
        p.set_defaults(func=_not_in_checkout)
        return
    add_arguments, run = found
    add_arguments(p)
    p.set_defaults(func=run)
