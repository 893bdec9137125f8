"""Flow and its confidence against the exact flow of generated static scenes, and the grid
conventions the bundle adjustment relies on."""

import numpy as np
import pytest

from mvrope.io.readers import read_sequence
from mvrope.slam.flow import DisFlowEstimator, endpoint_errors, induced_flow, pool_flow
from mvrope.slam.grid import Grid
from mvrope.slam.lie import se3_exp
from mvrope.types import Intrinsics
from sim.config import scene_config_from_dict
from sim.generator import generate_sequence
from sim.optical_flow import FlowCamera, optical_flow

EPE_ADJACENT_PX = 0.6
"""DIS (medium preset) between adjacent frames: confident pixels within 0.6 px mean end-point
error (measured ~0.4 px at 320x240; the scene's low-texture laptop and bowl dominate the rest)."""
EPE_ULTRAFAST_PX = 1.6
"""The ULTRAFAST preset (the fast profile's tracking flow) on the same frames: 1.28 px measured."""
EPE_PREDICTED_PX = 0.8
"""Keyframes 6 frames apart, measured around a prediction 5 mm / 0.3 deg off: confident pixels
within 0.8 px (measured ~0.5 px; without the prediction DIS aliases on the checkered floor, >3 px)."""
CONFIDENT = 0.5

SCENE = {"seed": 3, "frames": 8, "objects": {"count": [3, 4]},
         "camera": {"width": 320, "height": 240, "fx": 270.0, "fy": 266.0, "cx": 161.5, "cy": 118.25,
                    "trajectory": "orbit", "radius_m": 0.65, "height_m": 0.45, "sweep_deg": 10.0}}


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    out = tmp_path_factory.mktemp("flowseq") / "seq"
    generate_sequence(scene_config_from_dict(SCENE), out)
    return read_sequence(out)


def exact_flow(K, fi, fj):
    """The exact flow i -> j of the generated scene and where it is valid (sim.optical_flow)."""
    h, w = fi.depth_gt_m.shape
    field = optical_flow(fi.depth_gt_m, fj.depth_gt_m, fi.T_world_cam, fj.T_world_cam, FlowCamera(K, w, h))
    return field.flow_px, field.valid


def test_induced_flow_of_a_translated_fronto_parallel_plane_is_the_closed_form_shift():
    K = Intrinsics(200.0, 180.0, 30.5, 20.25, 64, 48).K
    depth = np.full((48, 64), 2.0)
    T_wi = np.eye(4)
    T_wj = np.eye(4)
    T_wj[:3, 3] = [0.05, -0.02, 0.0]  # camera j moved right and up: points move left and down
    field = optical_flow(depth, depth, T_wi, T_wj, FlowCamera(K, 64, 48))
    flow, valid = field.flow_px, field.valid
    expected = np.array([-200.0 * 0.05 / 2.0, 180.0 * 0.02 / 2.0])
    assert np.abs(flow[valid] - expected).max() < 1e-5  # float32 output, as induced_flow
    assert valid.mean() > 0.8
    induced = induced_flow(K, 1.0 / depth, np.linalg.inv(T_wi), np.linalg.inv(T_wj))
    assert np.abs(induced[valid] - expected).max() < 1e-5  # float32 output


def test_grid_cell_points_are_block_centres_and_grid_rays_match_full_resolution_rays():
    intr = Intrinsics(262.0, 258.0, 163.5, 117.25, 320, 240)
    g = Grid.from_intrinsics(intr)
    assert (g.h, g.w) == (30, 40)
    uv_full = g.to_full(g.uv().reshape(-1, 2))
    assert np.allclose(uv_full[0], [3.5, 3.5]) and np.allclose(g.to_grid(uv_full), g.uv().reshape(-1, 2))
    rays_full = np.stack([(uv_full[:, 0] - intr.cx) / intr.fx, (uv_full[:, 1] - intr.cy) / intr.fy], 1)
    assert np.allclose(g.rays()[:, :2], rays_full)
    # pooling a flow field affine in the pixel gives its value at the block centre
    v, u = np.mgrid[0:240, 0:320].astype(np.float64)
    flow = np.stack([0.01 * u + 0.5, -0.02 * v + 1.0], -1)
    pooled = pool_flow(flow, np.ones((240, 320)), g)
    want = g.to_grid(uv_full + np.stack([0.01 * uv_full[:, 0] + 0.5, -0.02 * uv_full[:, 1] + 1.0], 1))
    assert np.allclose(pooled.target_uv.reshape(-1, 2), want)


def _epe_report(name, flow, conf, flow_true, valid):
    e = endpoint_errors(flow, flow_true, valid)
    w = conf[valid]
    weighted = float((e * w).sum() / w.sum())
    confident = float(e[w > CONFIDENT].mean())
    print(f"{name}: EPE all {e.mean():.3f} px, median {np.median(e):.3f}, confidence-weighted {weighted:.3f}, "
          f"confident ({np.mean(w > CONFIDENT):.0%} of pixels) {confident:.3f}")
    return e.mean(), weighted, confident


def test_dis_flow_between_adjacent_frames_is_subpixel_where_confident_and_confidence_lowers_the_error(sequence):
    est = DisFlowEstimator()
    fi, fj = sequence.frame(2), sequence.frame(3)
    f_ij, _, c_ij, _ = est.full_resolution(fi.color_rgb, fj.color_rgb)
    true, valid = exact_flow(sequence.intrinsics.K, fi, fj)
    mean, weighted, confident = _epe_report("adjacent frames", f_ij, c_ij, true, valid)
    assert confident < EPE_ADJACENT_PX
    assert weighted < mean


def test_flow_measured_around_a_prediction_is_subpixel_across_a_keyframe_gap(sequence):
    est = DisFlowEstimator()
    rng = np.random.default_rng(0)
    fi, fj = sequence.frame(0), sequence.frame(6)
    K = sequence.intrinsics.K
    T_cw_i, T_cw_j = np.linalg.inv(fi.T_world_cam), np.linalg.inv(fj.T_world_cam)
    T_cw_j_guess = se3_exp(np.concatenate([rng.normal(0, 0.005, 3), rng.normal(0, 0.005, 3)])[None])[0] @ T_cw_j
    q_i = np.where(fi.depth_m > 0, 1 / np.maximum(fi.depth_m, 1e-6), 0.3)
    q_j = np.where(fj.depth_m > 0, 1 / np.maximum(fj.depth_m, 1e-6), 0.3)
    init_ij = induced_flow(K, q_i, T_cw_i, T_cw_j_guess)
    init_ji = induced_flow(K, q_j, T_cw_j_guess, T_cw_i)
    f_ij, _, c_ij, _ = est.full_resolution(fi.color_rgb, fj.color_rgb, init_ij, init_ji)
    true, valid = exact_flow(K, fi, fj)
    mean, weighted, confident = _epe_report("6-frame gap, predicted", f_ij, c_ij, true, valid)
    assert confident < EPE_PREDICTED_PX
    assert weighted < mean
    # the pooled grid flow agrees with the exact flow pooled the same way
    g = Grid.from_intrinsics(sequence.intrinsics)
    pooled = pool_flow(f_ij, c_ij, g)
    exact = pool_flow(true, valid.astype(np.float64), g)
    both = (pooled.weight > CONFIDENT) & (exact.weight > 0.99)
    err_grid = np.linalg.norm(pooled.target_uv - exact.target_uv, axis=-1)[both]
    print(f"grid (1/8) end-point error on confident cells: mean {err_grid.mean():.4f} grid px "
          f"({np.mean(both):.0%} of cells)")
    assert err_grid.mean() < EPE_PREDICTED_PX / g.factor


BLOCK_MEAN_REL = 1e-12
"""OpenCV's area resize at an integer factor is the block mean: equal to summation round-off."""


@pytest.mark.parametrize("shape", [(240, 320), (244, 327, 2)])
def test_grid_block_mean_equals_the_mean_over_each_cells_block(shape):
    rng = np.random.default_rng(5)
    grid = Grid.from_intrinsics(Intrinsics(262.0, 258.0, 163.5, 117.25, shape[1], shape[0]))
    image = rng.normal(3.0, 2.0, shape)
    expected = grid.blocks(image).mean(axis=2)
    got = grid.block_mean(image)
    assert got.shape == expected.shape
    assert np.abs(got - expected).max() < BLOCK_MEAN_REL * np.abs(expected).max()


def test_the_photometric_check_compares_after_the_exposure_gain_between_the_two_images():
    # Auto-exposure scales a whole image: a 20 % brighter copy (zero flow) differs by ~25 DN at mid
    # grey, twice PHOTO_SIGMA_DN, yet it is the same view; after the global gain it matches exactly.
    from mvrope.slam.flow import pixel_confidence

    rng = np.random.default_rng(3)
    gray = rng.uniform(40, 200, (60, 80)).astype(np.uint8)
    brighter = np.clip(np.rint(gray.astype(np.float64) * 1.2), 0, 255).astype(np.uint8)
    zero = np.zeros((60, 80, 2), np.float32)
    conf = pixel_confidence(gray, brighter, zero, zero)
    assert conf.min() > 0.99  # rounding to 8 bits leaves at most half a DN after the gain
    shifted = np.roll(brighter, 7, axis=1)  # a wrong match stays unconfident
    assert np.median(pixel_confidence(gray, shifted, zero, zero)) < 0.05


def test_the_tracking_flow_uses_its_own_preset_and_is_coarser(sequence):
    """DisFlowEstimator(track_preset=ULTRAFAST).flow is OpenCV's ULTRAFAST DIS exactly (the edges
    keep MEDIUM). On adjacent frames it errs about 3x as much as MEDIUM where confident (1.28 px
    measured at 320x240, EPE_ULTRAFAST_PX): good enough to seed a keyframe pose that the edges
    then refine, which is why only the fast profile uses it."""
    import cv2

    from mvrope.slam.flow import pixel_confidence, to_gray

    est = DisFlowEstimator(track_preset=cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST)
    fi, fj = sequence.frame(2), sequence.frame(3)
    gi, gj = to_gray(fi.color_rgb), to_gray(fj.color_rgb)
    flow = est.flow(gi, gj)
    np.testing.assert_array_equal(flow, cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST).calc(gi, gj, None))
    assert not np.array_equal(flow, cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM).calc(gi, gj, None))
    true, valid = exact_flow(sequence.intrinsics.K, fi, fj)
    _, _, confident = _epe_report("adjacent frames, ultrafast", flow, pixel_confidence(gi, gj, flow, None), true, valid)
    assert EPE_ADJACENT_PX < confident < EPE_ULTRAFAST_PX
