"""The ``mvrope`` command line: each verb lives in its own module of this package.

A verb module exposes ``register(subparsers)``, which adds its parser and sets
``func=<callable(args) -> int>``. Verbs only parse, call a library function and report.
Any :class:`mvrope.errors.MvropeError` becomes one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from mvrope.errors import MvropeError

VERB_MODULES = (
    "mvrope.cli.generate",
    "mvrope.cli.ablate",
    "mvrope.cli.eval_pose",
    "mvrope.cli.eval_traj",
    "mvrope.cli.demo",
    "mvrope.cli.run",
    "mvrope.cli.dataset",
    "mvrope.cli.train",
    "mvrope.cli.sweep",
    "mvrope.cli.export",
    "mvrope.cli.view",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mvrope", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    sub = parser.add_subparsers(dest="verb", required=True, metavar="VERB")
    for name in VERB_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(levelname)s %(name)s: %(message)s")
    for noisy in ("OpenGL", "trimesh", "matplotlib", "PIL"):  # third-party chatter at INFO
        logging.getLogger(noisy).setLevel(logging.DEBUG if args.verbose else logging.WARNING)
    try:
        return int(args.func(args) or 0)
    except MvropeError as exc:
        print(f"mvrope {args.verb}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
