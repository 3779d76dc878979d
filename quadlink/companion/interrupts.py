"""SIGINT and SIGTERM as a counter the flight's loop reads."""
from __future__ import annotations

import signal
import threading


class Interrupts:
    """SIGINT / SIGTERM become a counter the loop reads: no KeyboardInterrupt in the middle of a
    socket call or a half-written log row."""

    def __init__(self, enabled: bool):
        self.count = 0
        self.seen = 0
        self.names: list[str] = []
        self._old = {}
        self.enabled = enabled and threading.current_thread() is threading.main_thread()

    def __enter__(self):
        if self.enabled:
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handler)
        return self

    def _handler(self, signum, frame):
        self.count += 1
        self.names.append("Ctrl-C" if signum == signal.SIGINT else "SIGTERM")

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)
        return False

    def poll(self):
        """Names of the interrupts that arrived since the last poll."""
        new = self.names[self.seen:self.count]
        self.seen = self.count
        return new
