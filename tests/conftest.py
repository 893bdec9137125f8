"""Test-wide settings: no writes outside pytest's temporary folders."""

import pytest


@pytest.fixture(autouse=True, scope="session")
def _private_cache(tmp_path_factory):
    """Convex decompositions are cached under $MVROPE_CACHE; keep the tests' cache private."""
    mp = pytest.MonkeyPatch()
    mp.setenv("MVROPE_CACHE", str(tmp_path_factory.mktemp("mvrope-cache")))
    yield
    mp.undo()


def pytest_configure(config):
    """MVROPE_FAULT=<name> puts one fault of tests/fault_injection.py in place for this run
    (benchmarks/fault_table.py), before the test modules import what it patches."""
    import os

    name = os.environ.get("MVROPE_FAULT")
    if name:
        import sys
        from pathlib import Path

        sys.path.insert(0, str(Path(__file__).parent))
        from fault_injection import apply_fault

        apply_fault(name)
