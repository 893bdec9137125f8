"""The long fuzz run of issue 14: every format's fuzz test (tests/fuzz/test_fuzz_readers.py) with
the ``long`` hypothesis profile (10,000 inputs per format, no input over 2 s), printing per format
the inputs tried, how many were read and refused (MvropeError), the failures and the wall time.

    python benchmarks/fuzz_long.py [--examples N] [--only FORMAT ...] [--jobs J]

Exit status 1 if any format failed (its falsifying example is printed).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
import traceback
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

FUZZ_DIR = Path(__file__).resolve().parent.parent / "tests" / "fuzz"


def _tests():
    sys.path.insert(0, str(FUZZ_DIR))
    sys.path.insert(0, str(FUZZ_DIR.parent.parent))
    import test_fuzz_readers

    return {name[len("test_fuzz_"):]: getattr(test_fuzz_readers, name)
            for name in dir(test_fuzz_readers) if name.startswith("test_fuzz_")}


def _long_profile(examples: int) -> None:
    """Select the long profile; before tests/fuzz/fuzz_settings.py is first imported."""
    os.environ["MVROPE_FUZZ"] = "long"
    os.environ["MVROPE_FUZZ_EXAMPLES"] = str(examples)


def run_format(fmt: str, examples: int) -> dict:
    _long_profile(examples)
    logging.disable(logging.WARNING)  # the readers' warnings about odd input, thousands of times
    test = _tests()[fmt]
    from fuzz_settings import REFUSED, TRIED

    start = time.perf_counter()
    failures, report = 0, ""
    try:
        test()
    except BaseException as exc:  # hypothesis re-raises each distinct failure (an ExceptionGroup for several)
        failures = len(exc.exceptions) if isinstance(exc, BaseExceptionGroup) else 1
        report = "".join(traceback.format_exception(exc))[-30_000:]
    tried, refused = TRIED[fmt], REFUSED[fmt]
    return {"format": fmt, "tried": tried, "refused": refused, "failures": failures,
            "seconds": time.perf_counter() - start, "report": report}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--examples", type=int, default=10_000, help="inputs per format (10000)")
    parser.add_argument("--only", nargs="*", help="formats to run (default: all)")
    parser.add_argument("--jobs", type=int, default=1, help="formats run in parallel processes (1)")
    args = parser.parse_args(argv)
    _long_profile(args.examples)
    formats = sorted(_tests())
    if args.only:
        unknown = set(args.only) - set(formats)
        if unknown:
            parser.error(f"unknown format(s) {sorted(unknown)}; known: {', '.join(formats)}")
        formats = [f for f in formats if f in args.only]
    print(f"{'format':<18} {'tried':>7} {'read':>7} {'refused':>8} {'failures':>9} {'s':>7}", flush=True)
    rows = []

    def show(row):
        rows.append(row)
        print(f"{row['format']:<18} {row['tried']:>7} {row['tried'] - row['refused']:>7} {row['refused']:>8} "
              f"{row['failures']:>9} {row['seconds']:>7.0f}", flush=True)
        if row["report"]:
            print(row["report"], flush=True)

    if args.jobs > 1:
        with ProcessPoolExecutor(args.jobs) as pool:
            for row in pool.map(run_format, formats, [args.examples] * len(formats)):
                show(row)
    else:
        for fmt in formats:
            show(run_format(fmt, args.examples))
    total = sum(r["tried"] for r in rows)
    failed = sum(r["failures"] for r in rows)
    print(f"{'all':<18} {total:>7} {'':>7} {'':>8} {failed:>9} {sum(r['seconds'] for r in rows):>7.0f}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
