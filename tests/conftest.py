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
