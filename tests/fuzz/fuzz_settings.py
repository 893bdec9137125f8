"""Hypothesis profiles of the fuzz harness, and the one property every reader must have.

``ci`` (the default): 80 inputs per format, the whole folder in well under a minute.
``long``: 10,000 inputs per format (``MVROPE_FUZZ=long``, or ``benchmarks/fuzz_long.py``).
Both refuse any input that takes over 2 s and keep no example database (nothing is written
into the repository); the ``@example`` regressions in the tests run under both.
"""

from __future__ import annotations

import os
import tempfile
from collections import Counter
from datetime import timedelta

from hypothesis import HealthCheck, settings
from hypothesis.configuration import set_hypothesis_home_dir

from mvrope.errors import MvropeError

# Hypothesis writes failing-example patches under its home folder (./.hypothesis by default):
# keep that out of the repository.
set_hypothesis_home_dir(tempfile.mkdtemp(prefix="mvrope-hypothesis-"))

DEADLINE = timedelta(seconds=2)
"""No single input may take longer (issue 14: "no input taking over 2 s")."""
_COMMON = dict(deadline=DEADLINE, database=None, print_blob=True,
               suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                      HealthCheck.filter_too_much])
settings.register_profile("ci", max_examples=int(os.environ.get("MVROPE_FUZZ_EXAMPLES", 80)), **_COMMON)
settings.register_profile("long", max_examples=int(os.environ.get("MVROPE_FUZZ_EXAMPLES", 10_000)), **_COMMON)
PROFILE = os.environ.get("MVROPE_FUZZ", "ci")
FUZZ = settings.get_profile(PROFILE)
"""Apply to each fuzz test (``@FUZZ``), so the profile does not leak into other tests."""

TRIED: Counter = Counter()
"""Inputs tried per format, in this process (benchmarks/fuzz_long.py prints them)."""
REFUSED: Counter = Counter()
"""Of those, how many the reader refused with an MvropeError (the rest it read)."""


def reads_or_refuses(fmt: str, read) -> None:
    """Call ``read()``: it may succeed or raise MvropeError; any other exception is a bug."""
    TRIED[fmt] += 1
    try:
        read()
    except MvropeError as exc:
        REFUSED[fmt] += 1
        assert "\n" not in str(exc), f"a multi-line error: {exc!r}"
