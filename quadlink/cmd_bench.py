"""`quadlink bench`: the benchmark table (the same as `python -m benchmarks`)."""
from __future__ import annotations


def add_parser(sub):
    from benchmarks.__main__ import add_arguments, run
    p = sub.add_parser("bench", help="measure every speed figure against its limit",
                       description="Run the benchmarks: one table, each figure beside a reference "
                                   "measured in the same run and its goal. --quick is CI-sized; it "
                                   "fails only on a crash, never on slowness.")
    add_arguments(p)
    p.set_defaults(func=run)
