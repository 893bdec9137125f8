"""Lens distortion (issue 15): OpenCV's radial-tangential and equidistant models, images rendered
distorted with depth, masks and NOCS in the same image, readers that undistort, and lenses that
fold the image refused in one line."""

import dataclasses
import json
import math

import cv2
import numpy as np
import pytest

from mvrope.cli import main as mvrope_main
from mvrope.errors import ConfigError
from mvrope.geometry.lens_distortion import LensDistortion, check_lens, pixel_rays
from mvrope.io.readers import read_sequence
from mvrope.io.sequence_folder import SequenceFolder
from mvrope.types import BACKGROUND_ID, Intrinsics
from sim.generator import generate_sensor_variants
from sim.render.lens_warp import LensWarp
from sim.sensors.camera_model import CAMERA_PRESETS, CameraModelParams
from sim.sensors.config import CameraTable
from sim.sensors.exposure_control import vignetting_gain

CAMERA = Intrinsics(300.0, 296.0, 161.5, 118.25, 320, 240)  # 56 deg across, fx != fy, off-centre
BARREL = LensDistortion("radtan", (-0.28, 0.09, 0.0012, -0.0008, -0.01))  # 15 px pulled in at the corners
FISHEYE = LensDistortion("equidistant", (0.04, -0.02, 0.006, -0.001))
LENSES = {"d435": CAMERA_PRESETS["d435"].lens, "barrel": BARREL, "fisheye": FISHEYE}


def blob_canvas(canvas: Intrinsics, centres: np.ndarray, sigma_px: float) -> np.ndarray:
    """(Hc, Wc) float32 pinhole image with a Gaussian blob of ``sigma_px`` at each (u, v) of ``centres``."""
    u, v = np.meshgrid(np.arange(canvas.width), np.arange(canvas.height))
    image = np.zeros((canvas.height, canvas.width), np.float64)
    for cu, cv in centres:
        image += np.exp(-((u - cu) ** 2 + (v - cv) ** 2) / (2 * sigma_px ** 2))
    return image.astype(np.float32)


def centroid(image: np.ndarray, near: np.ndarray, radius: int) -> np.ndarray:
    """Intensity-weighted (u, v) centroid of ``image`` in the window of ``radius`` around ``near``."""
    u0, v0 = np.rint(near).astype(int)
    patch = image[v0 - radius:v0 + radius + 1, u0 - radius:u0 + radius + 1].astype(np.float64)
    dv, du = np.mgrid[-radius:radius + 1, -radius:radius + 1]
    return np.array([u0 + (patch * du).sum() / patch.sum(), v0 + (patch * dv).sum() / patch.sum()])


@pytest.mark.parametrize("name", LENSES)
def test_distorted_image_round_trips_through_opencv_undistort_points_to_005_px(name):
    # Blobs drawn at known pinhole positions of the canvas, resampled into the distorted image: their
    # centroids there must be cv2.projectPoints of their rays, and cv2.undistortPoints (run to
    # convergence: OpenCV's default five iterations are not an inverse on a strong lens) must take
    # them back to the pinhole positions. 0.05 px is the bound. What is left is cv2.remap's
    # fixed-point bilinear weights (sample positions rounded to 1/32 px): 0.014 px worst on the D435,
    # 0.03-0.04 px on the strong lenses, whose undistortion magnifies the corners.
    lens = LENSES[name]
    warp = LensWarp.build(CAMERA, lens)
    # a 7 x 5 grid out to 12 px from the edges, blobs 35 px apart or more, off the pixel grid by a third
    u, v = np.meshgrid(np.linspace(12, CAMERA.width - 13, 7) + 0.3, np.linspace(12, CAMERA.height - 13, 5) - 0.4)
    distorted_px = np.column_stack([u.ravel(), v.ravel()])
    rays = lens.undistort(distorted_px, CAMERA.K)
    canvas_px = rays * [warp.canvas.fx, warp.canvas.fy] + [warp.canvas.cx, warp.canvas.cy]
    image = warp.color(blob_canvas(warp.canvas, canvas_px, 2.0))
    found = np.array([centroid(image, p, 9) for p in distorted_px])
    projected = lens.project(rays, CAMERA.K)
    assert np.abs(projected - distorted_px).max() < 1e-6  # OpenCV's two directions agree
    assert np.abs(found - projected).max() < 0.05
    undistort = cv2.fisheye.undistortPoints if lens.is_fisheye else cv2.undistortPoints
    kwargs = {"criteria": (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)}
    back = undistort(found.reshape(-1, 1, 2), CAMERA.K, lens.cv_coeffs, P=CAMERA.K, **kwargs).reshape(-1, 2)
    assert np.abs(back - (rays * [CAMERA.fx, CAMERA.fy] + [CAMERA.cx, CAMERA.cy])).max() < 0.05


def test_the_canvas_holds_every_ray_of_the_distorted_image():
    for lens in LENSES.values():
        warp = LensWarp.build(CAMERA, lens)
        assert warp.canvas.fx == CAMERA.fx and warp.canvas.fy == CAMERA.fy
        for m, size in ((warp.map_x, warp.canvas.width), (warp.map_y, warp.canvas.height)):
            assert m.min() >= 1.5 and m.max() <= size - 2.5  # inside with the bilinear margin
    barrel = LensWarp.build(CAMERA, BARREL)  # barrel: the corners see wider than the pinhole image
    assert barrel.canvas.width > CAMERA.width and barrel.canvas.height > CAMERA.height


def test_folding_is_found_where_the_radial_map_turns_back():
    # r_d = r (1 + k1 r^2) peaks at r = 1 / sqrt(-3 k1) with r_d = 2/3 r; an image whose corners
    # reach below that (0.5 % margin) is accepted, one that reaches past it is refused.
    k1 = -0.1
    peak = 2 / 3 / math.sqrt(-3 * k1)  # 1.217 in normalised distorted coordinates
    lens = LensDistortion("radtan", (k1, 0.0, 0.0, 0.0))

    def square_camera(corner_radius):
        side = 200
        f = (side / 2) * math.sqrt(2) / corner_radius
        return np.array([[f, 0, (side - 1) / 2], [0, f, (side - 1) / 2], [0, 0, 1]]), side

    K, side = square_camera(0.99 * peak)
    check_lens(lens, K, side, side)
    K, side = square_camera(1.01 * peak)
    with pytest.raises(ValueError, match="folds the 200x200 image: its radial map turns back 61.3 deg") as info:
        check_lens(lens, K, side, side)
    assert "\n" not in str(info.value)
    # equidistant: theta_d = theta (1 + k1 theta^2) peaks at theta = 1 / sqrt(-3 k1) = 60.4 deg for k1 = -0.3
    fisheye = LensDistortion("equidistant", (-0.3, 0.0, 0.0, 0.0))
    K, side = square_camera(1.01 * 2 / 3 / math.sqrt(0.9))
    with pytest.raises(ValueError, match="turns back 60.4 deg"):
        check_lens(fisheye, K, side, side)


def test_bad_lens_settings_are_one_line_config_errors(tmp_path, tiny_scene):
    cases = [({"distortion_model": "brown"}, "distortion_model: expected one of none, radtan, equidistant"),
             ({"distortion_model": "radtan", "distortion_coeffs": (0.1, 0.0)}, "takes k1 k2 p1 p2 \\[k3\\], got 2"),
             ({"distortion_model": "equidistant", "distortion_coeffs": (0.1,) * 5}, "takes k1 k2 k3 k4, got 5"),
             ({"distortion_model": "none", "distortion_coeffs": (0.1, 0, 0, 0)}, "empty with distortion_model 'none'"),
             ({"distortion_model": "radtan", "distortion_coeffs": (math.nan, 0, 0, 0)}, "finite numbers")]
    for kw, message in cases:
        with pytest.raises(ConfigError, match=message) as info:
            CameraModelParams(**kw)
        assert "\n" not in str(info.value) and str(info.value).startswith("sensors.camera.distortion_")
    # a lens that folds this scene's image: refused before anything is written, exit 2 on the command line
    folding = tiny_scene.replace(sensors=dataclasses.replace(tiny_scene.sensors, camera=CameraTable(
        model="d435", distortion_model="radtan", distortion_coeffs=(-0.6, 0.0, 0.0, 0.0))))
    with pytest.raises(ConfigError, match="sensors.camera: distortion radtan .* folds the 160x120 image"):
        generate_sensor_variants([folding], [tmp_path / "folded"])
    assert not (tmp_path / "folded").exists()
    scene = tmp_path / "fold.toml"
    scene.write_text((tmp_path / "scene.toml").read_text()
                     + "[sensors.camera]\nmodel = 'phone'\ndistortion_coeffs = [-0.6, 0.0, 0.0, 0.0]\n")
    assert mvrope_main(["generate", "--out", str(tmp_path / "cli"), "--scene", str(scene), "--no-progress"]) == 2
    assert not (tmp_path / "cli").exists()


def test_vignetting_of_a_distorted_image_follows_each_pixels_ray():
    rays = pixel_rays(BARREL, CAMERA.K, CAMERA.width, CAMERA.height)
    gain = vignetting_gain(CAMERA.K, CAMERA.height, CAMERA.width, 0.5, rays)
    theta = np.arctan(np.hypot(rays[0, 0, 0], rays[0, 0, 1]))  # the corner's ray, wider than its pinhole angle
    assert gain[0, 0] == pytest.approx(1 - 0.5 * (1 - math.cos(theta) ** 4), abs=1e-12)
    assert gain[0, 0] < vignetting_gain(CAMERA.K, CAMERA.height, CAMERA.width, 0.5)[0, 0]


def lens_scene(tiny_scene, lens: LensDistortion | None):
    table = CameraTable(model="d435", **{k: v for k, v in PLAIN.items()},
                        **({"distortion_model": "none", "distortion_coeffs": ()} if lens is None else
                           {"distortion_model": lens.model, "distortion_coeffs": lens.coeffs}))
    return tiny_scene.replace(sensors=dataclasses.replace(tiny_scene.sensors, depth="ideal", camera=table))


PLAIN = {"exposure_s": 0.0, "readout_s": 0.0, "time_offset_s": 0.0, "timestamp_jitter_s": 0.0, "vignetting": 0.0,
         "auto_exposure": False, "focal_error_rel": 0.0, "cx_error_px": 0.0, "cy_error_px": 0.0, "read_noise_e": 0.0,
         "full_well_e": 1e6, "bayer": False}
"""The D435 with everything but its lens off, and a million-electron well: shot noise of 0.1 %
(0.3 DN), so the images differ only by the lens."""


def depth_range_3x3(depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(min, max) of each pixel's 3 x 3 neighbourhood: where nearest sampling half a pixel off can land."""
    H, W = depth.shape
    pad = np.pad(depth, 1, mode="edge")
    windows = np.stack([pad[1 + dv:1 + dv + H, 1 + du:1 + du + W] for dv in (-1, 0, 1) for du in (-1, 0, 1)])
    return windows.min(0), windows.max(0)


def test_generated_lens_images_depth_masks_and_nocs_agree_with_the_pinhole_truth(tmp_path, tiny_scene):
    # The same scene through a pinhole and through the barrel lens. Each distorted pixel looks along
    # its undistorted ray, so it must show what the pinhole image shows at K [x, y, 1]: the same
    # instance, the same z-depth (nearest sampling on both sides: within the 3x3 range of the pinhole
    # depth there) and the same NOCS (8-bit coords: within 2 steps).
    out = [tmp_path / "pinhole", tmp_path / "barrel"]
    generate_sensor_variants([lens_scene(tiny_scene, None), lens_scene(tiny_scene, BARREL)], out)
    pinhole, barrel = SequenceFolder(out[0]), SequenceFolder(out[1], undistort=False)
    I = pinhole.intrinsics
    intrinsics = json.loads((out[1] / "sequence.json").read_text())["intrinsics"]
    assert intrinsics["distortion_model"] == "radtan" and intrinsics["distortion_coeffs"] == list(BARREL.coeffs)
    assert "distortion_model" not in json.loads((out[0] / "sequence.json").read_text())["intrinsics"]
    rays = pixel_rays(BARREL, I.K, I.width, I.height)
    u = np.rint(I.fx * rays[..., 0] + I.cx).astype(int)
    v = np.rint(I.fy * rays[..., 1] + I.cy).astype(int)
    inside = (u >= 1) & (u < I.width - 1) & (v >= 1) & (v < I.height - 1)
    assert 0.5 < inside.mean() < 0.95  # the barrel's rim sees beyond the pinhole image
    for i in range(len(pinhole)):
        a, b = pinhole.frame(i), barrel.frame(i)
        same_id = b.mask[inside] == a.mask[v[inside], u[inside]]
        assert same_id.mean() > 0.99  # measured 0.994; the rest: pixels on an outline, half a pixel either way
        lo, hi = (w[v[inside], u[inside]] for w in depth_range_3x3(a.depth_gt_m))
        d = b.depth_gt_m[inside]
        assert np.mean((d >= lo - 1e-3) & (d <= hi + 1e-3)) > 0.999  # measured 0.9996; 1 mm: the PNG's millimetres
        on_object = same_id & (b.mask[inside] != BACKGROUND_ID)
        nocs_a = a.nocs[v[inside], u[inside]][on_object]
        nocs_b = b.nocs[inside][on_object]
        assert np.median(np.abs(nocs_a - nocs_b)) < 1.5 / 255  # measured 1 step: the coords' dither
        # the colour: a distorted image, not the pinhole one (12 DN apart on average)
        assert np.mean(np.abs(b.color_rgb.astype(float) - a.color_rgb)) > 6.0


def test_the_reader_undistorts_a_lens_sequence_back_onto_its_pinhole_camera(tmp_path, tiny_scene):
    out = [tmp_path / "pinhole", tmp_path / "barrel"]
    generate_sensor_variants([lens_scene(tiny_scene, None), lens_scene(tiny_scene, BARREL)], out)
    pinhole = read_sequence(out[0])
    undistorted = read_sequence(out[1])
    raw = read_sequence(out[1], undistort=False)
    assert undistorted.intrinsics == pinhole.intrinsics
    assert undistorted.meta["distortion"] == {"model": "radtan", "coefficients": list(BARREL.coeffs),
                                              "applied": "undistorted on load onto the same K"}
    assert raw.meta["distortion"]["applied"] == "none: images as recorded"
    assert "distortion" not in pinhole.meta
    for i in range(len(pinhole)):
        a, b, r = pinhole.frame(i), undistorted.frame(i), raw.frame(i)
        assert not np.array_equal(r.color_rgb, b.color_rgb)
        # a barrel lens sees the whole pinhole field: every undistorted pixel has a source
        assert abs(np.mean(b.depth_gt_m > 0) - np.mean(a.depth_gt_m > 0)) < 0.005
        assert np.mean(b.mask == a.mask) > 0.99  # measured 0.995: outlines, resampled twice
        both = (a.mask == b.mask) & (a.depth_gt_m > 0)
        lo, hi = depth_range_3x3(a.depth_gt_m)  # resampled twice by nearest pixel: within a pixel
        assert np.mean((b.depth_gt_m[both] >= lo[both] - 1e-3) & (b.depth_gt_m[both] <= hi[both] + 1e-3)) > 0.995  # measured 0.997
        # two bilinear resamplings soften edges: measured 2.0 DN mean against 12 before undistortion
        assert np.mean(np.abs(b.color_rgb[2:-2, 2:-2].astype(float) - a.color_rgb[2:-2, 2:-2])) < 2.6
        on_object = both & (a.mask != BACKGROUND_ID)
        assert np.median(np.abs(b.nocs[on_object] - a.nocs[on_object])) < 1.5 / 255
        assert b.right_rgb.shape == a.right_rgb.shape
        assert np.mean(np.abs(b.right_rgb[2:-2, 2:-2].astype(float) - a.right_rgb[2:-2, 2:-2])) < 2.6


def test_a_pincushion_lens_is_undistorted_onto_a_zoomed_pinhole_with_a_source_for_every_pixel(tmp_path, tiny_scene):
    # r_d = r (1 + k1 r^2), k1 > 0, pulls the image's corners in: the pinhole image of the same K would
    # have a black rim (static texture to the flow: the stereo SLAM lost 19 of 60 frames on the D435's
    # lens before this). The reader zooms by the s that takes the corner ray r_c / s onto the corner:
    # (1 / s) (1 + k1 r_c^2 / s^2) = 1, i.e. s^3 - s^2 - k1 r_c^2 = 0.
    from mvrope.geometry.lens_distortion import covering_zoom

    k1 = 0.15
    lens = LensDistortion("radtan", (k1, 0.0, 0.0, 0.0))
    K = np.array([[140.0, 0, 79.5], [0, 140.0, 59.5], [0, 0, 1]])
    r_c = math.hypot(80.0 / 140.0, 60.0 / 140.0)  # the pixel edge at the corner, (-0.5, -0.5)
    roots = np.roots([1.0, -1.0, 0.0, -k1 * r_c ** 2])
    s = float(max(r.real for r in roots if abs(r.imag) < 1e-12))
    assert covering_zoom(lens, K, 160, 120) == pytest.approx(s, abs=2e-5) and s > 1.02
    assert covering_zoom(BARREL, CAMERA.K, CAMERA.width, CAMERA.height) == 1.0
    out = tmp_path / "pincushion"
    config = lens_scene(tiny_scene, lens)
    generate_sensor_variants([config], [out])
    seq = read_sequence(out)
    recorded = SequenceFolder(out, undistort=False).intrinsics
    zoom = covering_zoom(lens, recorded.K, recorded.width, recorded.height)
    assert seq.intrinsics.fx == pytest.approx(recorded.fx * zoom) and seq.intrinsics.cx == recorded.cx
    assert seq.meta["distortion"]["applied"].startswith(f"undistorted on load onto K with fx and fy times {zoom:.6f}")
    for i in range(len(seq)):
        frame = seq.frame(i)
        dark = np.all(frame.color_rgb == 0, axis=-1)
        assert not dark[0].any() and not dark[-1].any() and not dark[:, 0].any() and not dark[:, -1].any()
