"""Shows that the regression suite catches a fault in each pipeline block (issue 13).

Runs tests/regression/test_pipeline_regression.py once clean (it must pass) and once per fault
of tests/fault_injection.py (MVROPE_FAULT=<name>, each in its own pytest process), then prints
the table: fault, the tests that failed. Exit status 1 when the clean run fails or a fault goes
uncaught.

    python benchmarks/fault_table.py [--json build/faults.json]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SUITE = "tests/regression/test_pipeline_regression.py"
sys.path.insert(0, str(ROOT / "tests"))

from fault_injection import FAULTS  # noqa: E402


def failed_tests(fault: str | None) -> tuple[list[str], int, float]:
    """(names of the failed or erroring tests, tests run, seconds) of one run of the suite."""
    env = dict(os.environ)
    env.pop("MVROPE_FAULT", None)
    if fault is not None:
        env["MVROPE_FAULT"] = fault
    with tempfile.TemporaryDirectory() as tmp:
        report = Path(tmp) / "report.xml"
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", SUITE,
                        f"--junitxml={report}"], cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL, check=False)
        seconds = time.perf_counter() - t0
        if not report.is_file():
            return [f"(pytest did not run: {fault})"], 0, seconds
        cases = ET.parse(report).getroot().iter("testcase")
        failed, n = [], 0
        for case in cases:
            n += 1
            if case.find("failure") is not None or case.find("error") is not None:
                failed.append(case.get("name"))
    return failed, n, seconds


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", metavar="FILE", help="write {fault: [failed tests]}")
    args = parser.parse_args()
    clean, n, seconds = failed_tests(None)
    print(f"clean run: {n} tests, {len(clean)} failed ({seconds:.0f} s)", flush=True)
    table = {"(none)": clean}
    for fault in FAULTS:
        table[fault], n, seconds = failed_tests(fault)
        print(f"  {fault}: {len(table[fault])} of {n} failed ({seconds:.0f} s)", flush=True)
    width = max(len(f) for f in table)
    print(f"\n{'fault':<{width}}  tests that failed")
    for fault, failed in table.items():
        print(f"{fault:<{width}}  {', '.join(failed) if failed else '-'}")
    uncaught = [f for f in FAULTS if not table[f]]
    print(f"\n{len(FAULTS) - len(uncaught)}/{len(FAULTS)} faults caught"
          + (f"; NOT caught: {', '.join(uncaught)}" if uncaught else "")
          + ("; the clean run FAILED" if clean else ""))
    if args.json:
        Path(args.json).write_text(json.dumps(table, indent=2) + "\n")
    return 1 if clean or uncaught else 0


if __name__ == "__main__":
    sys.exit(main())
