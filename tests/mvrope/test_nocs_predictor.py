"""The NOCS predictor's parts: ROI sampling that lines features, masks and targets up exactly,
the network's per-category outputs, bin decoding, checkpoints (safe, validated), inference."""

import io
import pickle

import numpy as np
import pytest
import torch
from torch.nn import functional as F

from mvrope.errors import InputFileError
from mvrope.objects.nocs_checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from mvrope.objects.nocs_net import NocsNet, NocsNetConfig, decode_bins
from mvrope.objects.nocs_predictor import NocsPredictor
from mvrope.objects.roi_crop import crop_nearest, instance_box, paste_roi, roi_grids, sample_points

SMALL = NocsNetConfig(input_height=48, input_width=64, base_channels=4, head_channels=8, roi_size=8)
# fx != fy style fixture for images: W != H, boxes off-centre
H, W = 61, 83


def test_instance_box_is_the_inclusive_min_max_of_the_mask():
    mask = np.zeros((H, W), bool)
    mask[10:20, 30:41] = True
    mask[25, 5] = True
    assert instance_box(mask) == (5, 10, 40, 25)
    assert instance_box(np.zeros((H, W), bool)) is None


@pytest.mark.parametrize("feature_scale", [1, 4])
def test_bilinear_roi_grid_samples_the_cell_centres_at_any_feature_resolution(feature_scale):
    """On an image whose value is its pixel x (or y) coordinate, bilinear sampling is exact: the
    sampled values must be the cell centres' coordinates, also from a 1/4-resolution map."""
    box, size = (7, 12, 50, 40), 8
    xs, ys = sample_points(box, size)
    h, w = H * feature_scale, W * feature_scale  # image size the grid is for (features are H x W)
    # a feature map at 1/feature_scale of the image: feature pixel j covers image pixels around
    # (j + 0.5) * scale - 0.5
    fx = (np.arange(W) + 0.5) * feature_scale - 0.5
    fy = (np.arange(H) + 0.5) * feature_scale - 0.5
    feat = torch.tensor(np.stack([np.broadcast_to(fx[None, :], (H, W)), np.broadcast_to(fy[:, None], (H, W))]),
                        dtype=torch.float64)[None]
    grid = roi_grids([tuple(feature_scale * v for v in box)], w, h, size).double()
    sampled = F.grid_sample(feat, grid, mode="bilinear", align_corners=False)[0].numpy()
    sx, sy = sample_points(tuple(feature_scale * v for v in box), size)
    np.testing.assert_allclose(sampled[0], np.broadcast_to(sx[None, :], (size, size)), atol=1e-9)
    np.testing.assert_allclose(sampled[1], np.broadcast_to(sy[:, None], (size, size)), atol=1e-9)


def test_nearest_crop_takes_the_pixel_under_each_cell_centre_and_paste_inverts_a_ramp():
    box, size = (7, 12, 50, 40), 8
    xs, ys = sample_points(box, size)
    ramp = np.broadcast_to(np.arange(W, dtype=np.float32)[None, :, None], (H, W, 1)).copy()
    crop = crop_nearest(ramp, box, size)
    assert np.abs(crop[..., 0] - xs[None, :]).max() <= 0.5  # nearest pixel
    smooth = np.broadcast_to(xs[None, :, None], (size, size, 1)).astype(np.float32)
    out = np.full((H, W, 1), np.nan, np.float32)
    mask = np.zeros((H, W), bool)
    mask[15:35, 10:45] = True
    paste_roi(smooth, box, mask, out)
    inside = mask.copy()
    inside[:, : int(np.ceil(xs[0]))] = inside[:, int(xs[-1]) + 1:] = False  # linear between centres
    np.testing.assert_allclose(out[inside, 0], ramp[inside, 0], atol=1e-4)
    assert np.isnan(out[~mask]).all()


def _inputs(n: int = 3, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    image = torch.rand((2, 3, SMALL.input_height, SMALL.input_width), generator=g)
    grids = roi_grids([(3, 4, 40, 30), (20, 10, 60, 50), (0, 0, 82, 60)][:n], W, H, SMALL.roi_size)
    return image, grids, torch.tensor([0, 1, 1][:n]), torch.ones(n, 1, 8, 8), torch.tensor([1, 3, 6][:n])


def test_network_outputs_per_roi_and_the_class_picks_its_own_head_channels():
    torch.manual_seed(0)
    net = NocsNet(SMALL).eval()
    image, grids, index, masks, classes = _inputs()
    with torch.no_grad():
        out = net(image, grids, index, masks, classes)
        assert out.shape == (3, 3, SMALL.n_bins, 8, 8)
        other = net(image, grids, index, masks, torch.tensor([2, 3, 6]))
    assert not torch.allclose(out[0], other[0])  # another class, other channels
    torch.testing.assert_close(out[1:], other[1:])  # the rest untouched
    reg = NocsNet(NocsNetConfig(**{**SMALL.to_dict(), "n_bins": 0})).eval()
    with torch.no_grad():
        values = reg(image, grids, index, masks, classes)
    assert values.shape == (3, 3, 8, 8) and float(values.min()) >= 0 and float(values.max()) <= 1


def test_decode_bins_gives_the_bin_centre_and_refines_between_neighbours():
    logits = torch.full((1, 1, 32, 1, 2), -30.0)
    logits[0, 0, 5, 0, 0] = 0.0  # certain: bin 5
    logits[0, 0, 9, 0, 1] = logits[0, 0, 10, 0, 1] = 0.0  # split evenly between bins 9 and 10
    out = decode_bins(logits)[0, 0, 0]
    torch.testing.assert_close(out, torch.tensor([5.5 / 32, 10.0 / 32]), atol=1e-6, rtol=0)
    edge = torch.full((1, 1, 32, 1, 1), -30.0)
    edge[0, 0, 0] = 0.0  # bin 0 has one neighbour only: still its centre
    torch.testing.assert_close(decode_bins(edge).flatten(), torch.tensor([0.5 / 32]), atol=1e-6, rtol=0)


@pytest.fixture()
def checkpoint_file(tmp_path):
    torch.manual_seed(1)
    net = NocsNet(SMALL)
    path = tmp_path / "ckpt.pt"
    save_checkpoint(path, Checkpoint(net=SMALL, weights=net.state_dict(), info={"steps": 0}))
    return path, net


def test_checkpoint_round_trip_predicts_the_same(checkpoint_file):
    path, net = checkpoint_file
    loaded = NocsPredictor.load(path, device="cpu")
    assert loaded.config == SMALL and loaded.info == {"steps": 0}
    net.eval()
    image, grids, index, masks, classes = _inputs()
    with torch.no_grad():
        torch.testing.assert_close(loaded.net(image, grids, index, masks, classes), net(image, grids, index, masks, classes))


def test_bad_checkpoints_are_one_line_errors_naming_the_file(checkpoint_file, tmp_path):
    path, _ = checkpoint_file
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(path.read_bytes()[:2000])
    foreign = tmp_path / "foreign.pt"
    torch.save({"state_dict": {}}, foreign)
    text = tmp_path / "text.pt"
    text.write_text("hello")
    wrong = tmp_path / "wrong.pt"
    bigger = NocsNetConfig(**{**SMALL.to_dict(), "base_channels": 8})
    save_checkpoint(wrong, Checkpoint(net=bigger, weights=NocsNet(SMALL).state_dict(), info={}))
    for bad, words in [(tmp_path / "missing.pt", "not found"), (truncated, "not a readable checkpoint"),
                       (foreign, "not an MV-ROPE NOCS predictor checkpoint"), (text, "not a readable checkpoint"),
                       (wrong, "weights do not fit")]:
        with pytest.raises(InputFileError) as err:
            NocsPredictor.load(bad, device="cpu")
        assert str(bad) in str(err.value) and words in str(err.value)
        assert "\n" not in str(err.value)


class _Exploit:
    def __reduce__(self):
        return (exec, ("open('PWNED', 'w').close()",))


def test_a_checkpoint_that_would_run_code_is_refused_without_running_it(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    evil = tmp_path / "evil.pt"
    buffer = io.BytesIO()
    torch.save({"format": "mvrope-nocs-predictor/1", "payload": _Exploit()}, buffer, pickle_module=pickle)
    evil.write_bytes(buffer.getvalue())
    with pytest.raises(InputFileError, match="not a readable checkpoint"):
        load_checkpoint(evil)
    assert not (tmp_path / "PWNED").exists()


def test_predict_fills_each_instance_mask_and_leaves_the_rest_nan(checkpoint_file):
    path, _ = checkpoint_file
    predictor = NocsPredictor.load(path, device="cpu")
    rng = np.random.default_rng(0)
    color = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
    mask = np.full((H, W), 255, np.uint8)
    mask[5:30, 10:40] = 1
    mask[35:55, 50:80] = 4
    nocs = predictor.predict(color, mask, (1, 4, 9), (2, 6, 1))  # id 9 is not in the mask
    assert nocs.shape == (H, W, 3) and nocs.dtype == np.float32
    on = mask != 255
    assert np.isfinite(nocs[on]).all() and np.isnan(nocs[~on]).all()
    assert float(nocs[on].min()) >= 0 and float(nocs[on].max()) <= 1
    only_first = predictor.predict(color, mask, (1,), (2,))
    assert np.isnan(only_first[mask == 4]).all()
