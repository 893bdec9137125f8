"""``python -m training.ship CKPT [--scores FILE.json]``: make CKPT the package's NOCS predictor
(mvrope/objects/weights/nocs_predictor.pt), compacted by :func:`training.train_nocs.ship_checkpoint`,
with the benchmark's scores (a JSON file of ``{"single_view": {...}, ...}``) in its info."""

from __future__ import annotations

import argparse
import json
import sys

from mvrope.errors import MvropeError
from mvrope.objects.nocs_checkpoint import shipped_checkpoint_path
from training.train_nocs import ship_checkpoint


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", help="a training checkpoint (mvrope train --out)")
    parser.add_argument("--scores", help="JSON file of measured scores to store in the checkpoint's info")
    parser.add_argument("--dest", default=str(shipped_checkpoint_path()), help="where to write (the package's file)")
    args = parser.parse_args(argv)
    try:
        scores = json.loads(open(args.scores).read()) if args.scores else None
        ship_checkpoint(args.checkpoint, args.dest, scores)
    except (MvropeError, OSError, ValueError) as exc:
        print(f"training.ship: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {args.dest}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
