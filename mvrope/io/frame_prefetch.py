"""Frames of a sequence read one ahead on a second thread.

PNG decoding (OpenCV) releases the GIL, so the next frame is read on the second core while the
caller works on this one. The frames and their order are exactly those of reading them one after
the other; an error reading a frame is raised where that frame is taken.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from typing import Iterable, Iterator

from mvrope.types import Frame, Sequence


def prefetched_frames(sequence: Sequence, indices: Iterable[int], parts=None) -> Iterator[Frame]:
    """``sequence.frame(i, parts)`` for each i of ``indices`` in order, each read while the one
    before it is in use (parts : as :meth:`mvrope.types.Sequence.frame`; None = all)."""
    indices = list(indices)
    if not indices:
        return
    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="frame-reader")
    try:
        pending = pool.submit(sequence.frame, indices[0], parts)
        for n in range(len(indices)):
            frame = pending.result()
            if n + 1 < len(indices):
                pending = pool.submit(sequence.frame, indices[n + 1], parts)
            yield frame
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
