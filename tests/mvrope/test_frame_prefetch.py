"""The frame reader that reads one frame ahead (mvrope.io.frame_prefetch) and the parts the
object stage asks for (mvrope.pipeline.keyframe_parts)."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from mvrope.io.frame_prefetch import prefetched_frames
from mvrope.pipeline import RunConfig, keyframe_parts
from mvrope.types import Frame, Intrinsics, Sequence


def counting_sequence(n: int, fail_at: int | None = None):
    """A Sequence whose frames are their index as an image; it records each read (index, parts,
    thread) and fails on frame ``fail_at``."""
    reads = []

    def load_frame(index, parts=None):
        reads.append((index, parts, threading.current_thread().name))
        if index == fail_at:
            raise OSError(f"frame {index}: truncated PNG")
        return Frame(index=index, timestamp_s=index / 30.0, color_rgb=np.full((2, 3, 3), index, np.uint8))

    seq = Sequence(name="counting", intrinsics=Intrinsics(10.0, 10.0, 1.0, 1.0, 3, 2),
                   timestamps_s=np.arange(n) / 30.0, load_frame=load_frame)
    return seq, reads


def test_prefetched_frames_are_the_frames_in_order_each_read_once_on_the_reader_thread():
    seq, reads = counting_sequence(10)
    indices = [7, 0, 3, 3, 9]
    frames = list(prefetched_frames(seq, indices, frozenset({"mask"})))
    assert [f.index for f in frames] == indices
    assert all(int(f.color_rgb[0, 0, 0]) == i for f, i in zip(frames, indices))
    assert [r[0] for r in reads] == indices
    assert all(r[1] == frozenset({"mask"}) for r in reads)
    assert all(r[2].startswith("frame-reader") for r in reads)


def test_prefetched_frames_read_at_most_one_ahead():
    seq, reads = counting_sequence(10)
    it = prefetched_frames(seq, range(10))
    first = next(it)
    assert first.index == 0
    assert len(reads) <= 2  # this frame and the next, not the whole sequence
    it.close()
    assert len(reads) <= 2


def test_a_frame_that_cannot_be_read_raises_where_it_is_taken():
    seq, _ = counting_sequence(5, fail_at=2)
    it = prefetched_frames(seq, range(5))
    assert [next(it).index, next(it).index] == [0, 1]
    with pytest.raises(OSError, match="frame 2: truncated PNG"):
        next(it)


def test_no_indices_no_reads():
    seq, reads = counting_sequence(3)
    assert list(prefetched_frames(seq, [])) == [] and reads == []


@pytest.mark.parametrize("config, expected", [
    (RunConfig(oracle_nocs=True), {"instances", "T_world_cam", "mask", "depth_gt_m", "nocs"}),
    (RunConfig(), {"instances", "T_world_cam", "mask", "depth_gt_m"}),
    (RunConfig(oracle_poses=True), {"instances", "T_world_cam", "mask", "depth_gt_m", "depth_m"}),
    (RunConfig(oracle_poses=True, oracle_depth=True, oracle_nocs=True),
     {"instances", "T_world_cam", "mask", "depth_gt_m", "nocs"}),
])
def test_the_object_stage_reads_only_the_parts_it_uses(config, expected):
    assert keyframe_parts(config) == expected  # never the right image
