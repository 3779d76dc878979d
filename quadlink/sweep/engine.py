"""Which offline engine flies a sweep: the compiled one (quadlink.offline.simulate's default;
it falls back to the Python loop only for a controller, trajectory or disturbance it does not
know). Its name is part of a sweep's hash, so one sweep's rows come from one engine."""
from __future__ import annotations

from quadlink.offline.simulate import simulate

ENGINE = "compiled"

__all__ = ["ENGINE", "simulate"]
