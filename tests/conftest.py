"""Hypothesis profiles. The default, used by the suite and CI, is derandomized: every run draws
the same examples, so a submission is never failed by a new random draw (a property found
wrong is a bug to fix, and it must then fail every time). To explore fresh examples, e.g. with
a long fuzz run:

    HYPOTHESIS_PROFILE=explore QUADLINK_FUZZ_EXAMPLES=20000 python -m pytest tests/test_reliability_fuzz.py
"""
import os

from hypothesis import settings

settings.register_profile("default", derandomize=True, print_blob=True)
settings.register_profile("explore", derandomize=False, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))


# Long real-time soaks (tens of seconds of wall time each: flood, two-GCS load, lossy link,
# long loops) are marked `soak` and run as their own CI step, with the same assertions:
#     QUADLINK_SOAK=1 python -m pytest -q -n 0 -m soak
# Without QUADLINK_SOAK=1 they are skipped, so the default run stays within minutes.
# Tests against a real autopilot SITL are marked `sitl` and skip themselves when none is named.
def pytest_collection_modifyitems(config, items):
    import pytest

    if os.environ.get("QUADLINK_SOAK") == "1":
        return
    skip = pytest.mark.skip(reason="soak test: run with QUADLINK_SOAK=1 python -m pytest -m soak")
    for item in items:
        if "soak" in item.keywords:
            item.add_marker(skip)
