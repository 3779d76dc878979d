"""`quadlink sweep ARGS...` in this process, with a Ctrl-C (SIGINT) sent at one chosen moment of
the sweep, so test_sweep_interrupt.py hits each moment every time instead of by a sleep:

    python tests/sweep_signal_driver.py MOMENT [--group] ARGS...

MOMENT is one of MOMENTS below. The signal goes to the main thread (where Python runs its
handlers, at once), or with --group to the whole process group, workers included, as a
terminal's Ctrl-C does (start the driver in a session of its own). No tests here.
"""
from __future__ import annotations

import os
import signal
import sys
import threading

MOMENTS = {
    "setup": "while the spec loads, before OUT exists",
    "start": "right after OUT is made, before any flight",
    "part2": "right after the second part is written",
    "write2": "while the second part is written: its file is there, not yet renamed",
    "twice": "after the second part, then again while the workers are being stopped",
    "summary": "while the summary is computed, after the last flight",
}


def main(argv: list[str]) -> int:
    moment, *args = argv
    group = args[:1] == ["--group"]
    if group:
        args = args[1:]
    assert moment in MOMENTS, f"moment {moment!r}: one of {', '.join(MOMENTS)}"

    def ctrl_c():
        if group:
            os.killpg(0, signal.SIGINT)
        else:
            signal.pthread_kill(threading.main_thread().ident, signal.SIGINT)

    from quadlink.sweep import runner, spec, storage, summary

    def before(module, name):
        real = getattr(module, name)

        def wrapped(*a, **k):
            ctrl_c()
            return real(*a, **k)
        setattr(module, name, wrapped)

    def after(module, name, call: int = 1):
        real, calls = getattr(module, name), []

        def wrapped(*a, **k):
            out = real(*a, **k)
            calls.append(1)
            if len(calls) == call:
                ctrl_c()
            return out
        setattr(module, name, wrapped)

    if moment == "setup":
        before(spec, "load_spec")
    elif moment == "start":
        after(storage, "open_sweep")
    elif moment in ("part2", "twice"):
        after(storage, "write_part", call=2)
        if moment == "twice":
            before(runner.LocalBackend, "stop")
    elif moment == "write2":
        after(storage.pq, "write_table", call=2)  # inside write_part, before the rename
    elif moment == "summary":
        before(summary, "summarize")
    from quadlink.cli.main import main as quadlink
    return quadlink(["sweep", *args])


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
