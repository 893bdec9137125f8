"""The MV-ROPE paper's results table as text: one row per method, the seven NOCS metrics (%)."""

from __future__ import annotations

from typing import Sequence

from mvrope.eval.nocs_eval import TABLE_KEYS

COLUMN_NAMES = {"iou25": "IoU25", "iou50": "IoU50", "iou75": "IoU75", "5deg2cm": "5°2cm",
                "5deg5cm": "5°5cm", "10deg2cm": "10°2cm", "10deg5cm": "10°5cm"}


def paper_table(rows: Sequence[tuple[str, dict | None]], extra: Sequence[str] = (),
                extra_values: Sequence[Sequence[str]] | None = None) -> str:
    """Fixed-width table: ``rows`` are (label, {metric key: percent} or None for "n/a", as is a
    missing key); ``extra``
    names more columns whose cells ``extra_values`` gives per row as strings."""
    width = max([len(label) for label, _ in rows] + [6])
    header = f"{'':<{width}} " + " ".join(f"{COLUMN_NAMES[k]:>7}" for k in TABLE_KEYS)
    header += "".join(f" {name:>10}" for name in extra)
    lines = [header]
    for i, (label, values) in enumerate(rows):
        cells = [f"{values[k]:>7.1f}" if values is not None and values.get(k) is not None else f"{'n/a':>7}"
                 for k in TABLE_KEYS]
        line = f"{label:<{width}} " + " ".join(cells)
        if extra_values is not None:
            line += "".join(f" {v:>10}" for v in extra_values[i])
        lines.append(line)
    return "\n".join(lines)
