"""NOCS predictor training in a tiny configuration: it makes real progress, resumes exactly,
fine-tunes, and refuses bad input before writing anything."""

import dataclasses

import numpy as np
import pytest
import torch

from mvrope.cli import main as mvrope_main
from mvrope.objects.nocs_checkpoint import load_checkpoint
from mvrope.objects.nocs_net import NocsNetConfig
from sim.config import load_scene_config
from sim.generator import generate_sequence
from training.train_nocs import TrainConfig, learning_rate, train

TINY_NET = NocsNetConfig(input_height=64, input_width=80, base_channels=8, head_channels=16, roi_size=16)
TINY = TrainConfig(steps=300, batch_size=4, lr=3e-3, warmup_steps=20, val_every=150, checkpoint_every=100,
                   val_views=8, workers=0, net=TINY_NET)
LOSS_BOUND = 1.5
"""Smoothed cross-entropy after 300 steps, per pixel and coordinate: it starts at ln 32 = 3.47 (no
knowledge of the bins) and measured 1.0 here (a network that stops learning stays near 3.4)."""
VAL_DROP = 0.8
"""The validation error at the end must be below this fraction of the error at step 0 (measured
0.26 -> 0.15, a ratio of 0.58: the held-out folder's shapes are new to the network)."""

SCENE = """
seed = {seed}
frames = 12
[objects]
count = [3, 4]
[camera]
width = 320
height = 240
trajectory = "orbit"
radius_m = 0.6
height_m = 0.45
sweep_deg = 90.0
"""


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """Three small generated sequences (36 views): two train, the third validates (split by folder)."""
    root = tmp_path_factory.mktemp("nocs-train-data")
    for i, seed in enumerate((21, 22, 23)):
        toml = root / f"scene{i}.toml"
        toml.write_text(SCENE.format(seed=seed))
        generate_sequence(load_scene_config(toml), root / "data" / f"seq{i}")
        toml.unlink()
    return root / "data"


def _val_l1(checkpoint):
    return load_checkpoint(checkpoint).info["val"]["val_l1"]


def test_learning_rate_warms_up_then_decays_to_its_floor():
    c = TrainConfig(steps=1000, lr=1e-3, warmup_steps=100, min_lr_fraction=0.02)
    assert learning_rate(c, 0) == pytest.approx(1e-5)
    assert learning_rate(c, 99) == pytest.approx(1e-3)
    assert learning_rate(c, 550) == pytest.approx(1e-3 * (0.02 + 0.98 * 0.5))
    assert learning_rate(c, 1000) == pytest.approx(2e-5)


def test_tiny_training_run_lowers_loss_and_validation_error(data, tmp_path):
    before = train([data], tmp_path / "start.pt", dataclasses.replace(TINY, steps=1, val_every=1, lr=1e-9))
    summary = train([data], tmp_path / "ckpt.pt", TINY)
    print(f"loss {summary.loss:.3f}, validation L1 {before.val['val_l1']:.4f} -> {summary.val['val_l1']:.4f}")
    assert summary.steps == 300
    assert summary.loss < LOSS_BOUND
    assert summary.val["val_l1"] < VAL_DROP * before.val["val_l1"]
    assert (tmp_path / "ckpt.png").stat().st_size > 1000 and (tmp_path / "ckpt.json").is_file()


def test_resumed_run_matches_an_uninterrupted_one(data, tmp_path):
    short = dataclasses.replace(TINY, steps=12, val_every=6, checkpoint_every=6)
    train([data], tmp_path / "whole.pt", short)
    train([data], tmp_path / "split.pt", short, max_steps_this_run=5)
    assert load_checkpoint(tmp_path / "split.pt").training["step"] == 5
    train([data], tmp_path / "split.pt", short, resume=True)
    a, b = load_checkpoint(tmp_path / "whole.pt"), load_checkpoint(tmp_path / "split.pt")
    assert b.training["step"] == 12
    for key, value in a.weights.items():
        torch.testing.assert_close(b.weights[key], value, atol=1e-6, rtol=1e-5, msg=key)


def test_fine_tuning_starts_from_the_given_weights(data, tmp_path):
    short = dataclasses.replace(TINY, steps=4, val_every=4, checkpoint_every=4)
    train([data], tmp_path / "base.pt", short)
    tuned = train([data], tmp_path / "tuned.pt", dataclasses.replace(short, steps=1, lr=1e-12),
                  init=tmp_path / "base.pt")
    base, out = load_checkpoint(tmp_path / "base.pt"), load_checkpoint(tmp_path / "tuned.pt")
    assert tuned.steps == 1
    key = "heads.0.0.weight"
    torch.testing.assert_close(out.weights[key], base.weights[key], atol=1e-8, rtol=0)


def _copy(data, dest):
    import shutil

    shutil.copytree(data, dest)
    return dest


@pytest.mark.parametrize("break_it, words", [
    (lambda d: (d / "seq1" / "0003_coord.png").unlink(), "0003_coord.png: missing"),
    (lambda d: (d / "seq1" / "0004_mask.png").write_bytes(b"not a png"), "0004_mask.png: not a readable image"),
    (lambda d: _shrink(d / "seq2" / "0002_coord.png"), "0002_coord.png: size 160x120 does not match"),
])
def test_bad_training_folder_is_one_line_exit_2_and_no_output(data, tmp_path, capsys, break_it, words):
    broken = _copy(data, tmp_path / "broken")
    break_it(broken)
    out = tmp_path / "out" / "ckpt.pt"
    capsys.readouterr()
    code = mvrope_main(["train", "--data", str(broken), "--out", str(out), "--steps", "2", "--input", "64x80",
                        "--base-channels", "8", "--head-channels", "8", "--workers", "0"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and words in err, err
    assert not out.parent.exists()


def _shrink(path):
    import cv2

    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(path), cv2.resize(image, (160, 120), interpolation=cv2.INTER_NEAREST))


def test_resume_without_a_checkpoint_and_bad_options_are_one_line_errors(data, tmp_path, capsys):
    cases = [(["--resume"], "checkpoint not found"), (["--input", "65x80"], "multiple of 16"),
             (["--bins", "1"], "n_bins"), (["--steps", "0"], "steps must be >= 1")]
    for extra, words in cases:
        capsys.readouterr()
        code = mvrope_main(["train", "--data", str(data), "--out", str(tmp_path / "c.pt"), "--workers", "0", *extra])
        err = capsys.readouterr().err.strip()
        assert code == 2 and len(err.splitlines()) == 1 and words in err, (extra, err)
    assert not (tmp_path / "c.pt").exists()


def test_shipped_form_is_smaller_and_resumes(data, tmp_path):
    import shutil

    from training.train_nocs import ship_checkpoint

    short = dataclasses.replace(TINY, steps=4, val_every=4, checkpoint_every=4)
    train([data], tmp_path / "run.pt", short)
    ship_checkpoint(tmp_path / "run.pt", tmp_path / "shipped.pt", scores={"single_view": {"iou50": 1.0}})
    shipped = load_checkpoint(tmp_path / "shipped.pt")
    moments = [v for s in shipped.training["optimizer"]["state"].values() for k, v in s.items() if k != "step"]
    assert moments and all(m.dtype == torch.bfloat16 for m in moments)
    assert (tmp_path / "shipped.pt").stat().st_size < (tmp_path / "run.pt").stat().st_size
    assert shipped.info["scores"] == {"single_view": {"iou50": 1.0}}
    for key, value in load_checkpoint(tmp_path / "run.pt").weights.items():
        torch.testing.assert_close(shipped.weights[key], value, atol=0, rtol=0)  # weights in full
    shutil.copy(tmp_path / "shipped.pt", tmp_path / "resumed.pt")
    resumed = train([data], tmp_path / "resumed.pt", dataclasses.replace(short, steps=6), resume=True)
    assert resumed.steps == 6


TINY_SEG = dataclasses.replace(TINY, net=dataclasses.replace(TINY_NET, segmentation_channels=8))
SEG_FG_IOU_BOUND = 0.3
"""Foreground IoU of the segmentation head on the held-out folder after the tiny run (300 steps,
two training folders at 40 x 32): at the start the head puts every pixel in one class (IoU 0, or
0.17 if that class is a category: the foreground's share of the pixels); measured 0.17 -> 0.42. The
class IoU is not asserted: two folders of 3-4 objects do not teach categories that carry over to
the held-out folder's new shapes (it measured 0); benchmarks/bench_segmenter.py scores that."""


def test_tiny_run_with_a_segmentation_head_learns_foreground_and_nocs(data, tmp_path):
    before = train([data], tmp_path / "start.pt", dataclasses.replace(TINY_SEG, steps=1, val_every=1, lr=1e-9))
    summary = train([data], tmp_path / "ckpt.pt", TINY_SEG)
    print(f"loss {summary.loss:.3f}, validation L1 {before.val['val_l1']:.4f} -> {summary.val['val_l1']:.4f}, "
          f"foreground IoU {before.val['val_seg_fg_iou']:.3f} -> {summary.val['val_seg_fg_iou']:.3f}")
    assert summary.val["val_seg_fg_iou"] > SEG_FG_IOU_BOUND > before.val["val_seg_fg_iou"]
    assert summary.val["val_l1"] < VAL_DROP * before.val["val_l1"]
    assert 0 <= summary.val["val_seg_miou"] <= 1


def test_fine_tuning_adds_a_segmentation_head_to_a_checkpoint_without_one(data, tmp_path):
    short = dataclasses.replace(TINY, steps=2, val_every=2, checkpoint_every=2)
    train([data], tmp_path / "base.pt", short)
    train([data], tmp_path / "tuned.pt", dataclasses.replace(TINY_SEG, steps=1, val_every=1, lr=1e-12),
          init=tmp_path / "base.pt")
    base, out = load_checkpoint(tmp_path / "base.pt"), load_checkpoint(tmp_path / "tuned.pt")
    assert base.net.segmentation_channels == 0 and out.net.segmentation_channels == 8
    assert set(out.weights) - set(base.weights) and all(k.startswith("segmentation.") for k in set(out.weights) - set(base.weights))
    for key in ("encoder.inc.0.weight", "heads.2.0.weight"):
        torch.testing.assert_close(out.weights[key], base.weights[key], atol=1e-8, rtol=0)
