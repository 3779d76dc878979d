"""Which offline engine flies a sweep: the compiled one where it is installed (same API as
quadlink.offline.simulate, much faster), else the Python one. Its name is part of a sweep's
hash: the two agree to rounding, not bit for bit, so one sweep's rows come from one engine."""
from __future__ import annotations

try:
    from quadlink.offline.engine import simulate
    ENGINE = "compiled"
except ModuleNotFoundError as _e:
    if _e.name != "quadlink.offline.engine":
        raise
    from quadlink.offline.simulate import simulate
    ENGINE = "python"

__all__ = ["ENGINE", "simulate"]
