"""From a scene configuration to a sequence folder with exact ground truth.

scene config -> ``scenes.build.build_scene`` -> ``sim.physics.settle`` -> ``sim.trajectory`` ->
``sim.render`` (colour, depth, ids in one pass; NOCS from geometry) -> ``sim.sensors`` (depth model,
right view, IMU, the colour camera's sensor model) -> ``mvrope.io`` writer.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import logging
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

import mvrope
from mvrope.errors import ConfigError
from mvrope.geometry.transforms import invert_transform
from mvrope.io.flow_png import encode_flow_png, encode_normals_png
from mvrope.io.imu_csv import format_imu_csv
from mvrope.io.nocs_models import camera_model_files, real_model_files
from mvrope.io.sequence_folder import (DEPTH_SCALE, MODEL_SUBSET, SCHEMA, FrameRecord, SequenceWriter,
                                       depth_to_png_mm, frame_stem)
from mvrope.types import BACKGROUND_ID, CATEGORY_IDS, SYMMETRIC_CATEGORIES, Intrinsics
from scenes.build import build_scene
from scenes.scene import Scene
from sim.config import SceneConfig
from sim.physics import SettleResult, settle
from sim.optical_flow import FlowCamera, optical_flow
from sim.render.lens_warp import LensWarp
from sim.render.nocs_map import coord_image, handle_pixel_count, object_pixels_canonical
from sim.render.scene_renderer import RenderedFrame, SceneRenderer
from sim.sensors import DepthView, SensorRig, sensor_rng
from sim.sensors.calibration_error import has_calibration_error, reported_intrinsics
from sim.sensors.camera_clock import has_clock_error, reported_timestamps
from sim.sensors.camera_model import CAMERA_KEY
from sim.sensors.exposure_control import CameraExposure
from sim.sensors.rolling_shutter import line_delay_s, rolling_shutter_color
from sim.trajectory import Trajectory, frame_times, make_trajectory

log = logging.getLogger(__name__)

ProgressCallback = Callable[[int, int], None]


def intrinsics_from_config(config: SceneConfig) -> Intrinsics:
    cam = config.camera
    if cam.fx is not None:
        return Intrinsics(cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height)
    return Intrinsics.from_fov(cam.width, cam.height, cam.hfov_deg)


def camera_trajectory(config: SceneConfig, seed: int) -> Trajectory:
    """The continuous-time camera path of the capture; its own random stream of ``seed``."""
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(0x7472616A,)))  # "traj"
    trajectory_config = dataclasses.replace(config.camera.trajectory, duration_s=config.duration_s)
    return make_trajectory(trajectory_config, rng)


def frame_rng(seed: int, index: int) -> np.random.Generator:
    """The random stream of frame ``index`` (NOCS dither; sensors have their own, ``sim.sensors.sensor_rng``)."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(0x6672, index)))  # "fr"


@dataclass(frozen=True)
class SettledScene:
    """A built scene with its objects at rest: what every frame renders."""

    scene: Scene
    physics: SettleResult
    intrinsics: Intrinsics
    trajectory: Trajectory
    timestamps_s: np.ndarray
    T_world_cam: np.ndarray


def prepare_scene(config: SceneConfig) -> SettledScene:
    """Build, settle and put a camera path through the scene of ``config`` (seed = config.seed)."""
    scene = build_scene(config, config.seed)
    physics = settle(scene, config.physics)
    if not physics.settled:
        log.warning("objects still moved after %.1f s of simulated time; using their last poses",
                    physics.sim_time_s)
    trajectory = camera_trajectory(config, config.seed)
    times = frame_times(config.frames, config.camera.fps) if config.frames > 1 else np.zeros(1)
    return SettledScene(scene, physics, intrinsics_from_config(config), trajectory, times,
                        trajectory.T_world_cam(times).reshape(-1, 4, 4))


def scene_meta_lines(scene: Scene) -> tuple[str, ...]:
    """Every frame's meta lines: "<inst_id> <class_id> <model_name>" for every instance of the
    scene, ids 1..n in order, in view or not. The NOCS loader takes instance i's box from line
    i - 1 (hughw19/NOCS_CVPR2019 dataset.py, process_data) and drops the ids not in the mask.
    Distractors have no instance id (255 in the mask), so no line and no class 0."""
    objects = sorted(scene.objects, key=lambda o: o.inst_id)
    if [o.inst_id for o in objects] != list(range(1, len(objects) + 1)):
        raise ValueError(f"instance ids must be 1..n, got {[o.inst_id for o in objects]}")
    return tuple(f"{o.inst_id} {CATEGORY_IDS[o.asset.category]} {o.asset.model_name}" for o in objects)


def scene_model_files(scene: Scene) -> dict[str, bytes]:
    """{path in the sequence folder: bytes} of every instance's model in the NOCS release's
    layout (:mod:`mvrope.io.nocs_models`, subset MODEL_SUBSET): the REAL files its meta lines
    name (metric extents and mesh) and the CAMERA-style folder (bbox.txt, model.obj: NOCS frame)."""
    files: dict[str, bytes] = {}
    for obj in scene.objects:
        for name, data in {**camera_model_files(obj.asset, MODEL_SUBSET),
                           **real_model_files(obj.asset, MODEL_SUBSET, obj.scale_m)}.items():
            if files.setdefault(name, data) != data:
                log.warning("%s: instances share the model name %r at different sizes; the file is "
                            "the first one's", name, obj.asset.model_name)
    return files


def frame_ground_truth(settled: SettledScene, rendered: RenderedFrame, T_world_cam: np.ndarray,
                       handle_min_pixels: int, rng: np.random.Generator) -> tuple[np.ndarray, tuple[str, ...], dict]:
    """(coord image, meta lines, gt dict) of one rendered frame: meta lines of every instance of
    the scene (:func:`scene_meta_lines`); gt of the instances in the mask. ``rng`` draws the coord
    image's rounding dither."""
    return view_ground_truth(settled.scene, settled.physics.T_world_obj, settled.intrinsics.K, rendered,
                             T_world_cam, handle_min_pixels, rng)


def view_ground_truth(scene: Scene, T_world_obj: dict[int, np.ndarray], K: np.ndarray, rendered: RenderedFrame,
                      T_world_cam: np.ndarray, handle_min_pixels: int, rng: np.random.Generator,
                      rays: np.ndarray | None = None) -> tuple[np.ndarray, tuple[str, ...], dict]:
    """:func:`frame_ground_truth` of a view of ``scene`` (objects at ``T_world_obj``) through a
    camera ``K`` (3x3) of its own; ``rays`` (H, W, 2): each pixel's normalised ray, for a distorted
    image (then K is not used)."""
    objects = {o.inst_id: o for o in scene.objects}
    T_cam_world = invert_transform(T_world_cam)
    T_cam_obj = {i: T_cam_world @ T_world_obj[i] for i in objects}
    pixels = object_pixels_canonical(rendered.depth_m, rendered.inst_ids, K,
                                     T_cam_obj, {i: o.scale_m for i, o in objects.items()}, rays)
    visible = pixels.visible_ids()  # every rendered surface has depth, so these are the mask's ids
    class_ids, RTs, scales, handles = [], [], [], []
    for i in visible:
        obj = objects[i]
        class_ids.append(CATEGORY_IDS[obj.asset.category])
        sRT = T_cam_obj[i].copy()
        sRT[:3, :3] *= obj.scale_m
        RTs.append(sRT)
        scales.append(obj.asset.nocs_extents)
        if obj.asset.handle_region is not None:
            n = handle_pixel_count(pixels, i, obj.asset.handle_region)
            handles.append(int(n >= handle_min_pixels))
        else:
            handles.append(1)
    gt = {
        "gt_class_ids": np.asarray(class_ids, dtype=np.int32),
        "gt_RTs": np.asarray(RTs, dtype=np.float64).reshape(-1, 4, 4),
        "gt_scales": np.asarray(scales, dtype=np.float64).reshape(-1, 3),
        "gt_handle_visibility": np.asarray(handles, dtype=np.int32),
        "inst_ids": np.asarray(visible, dtype=np.int32),
    }
    return coord_image(pixels, *rendered.depth_m.shape, rng), scene_meta_lines(scene), gt


def objects_json(settled: SettledScene) -> list[dict]:
    out = []
    for obj in settled.scene.objects:
        out.append({
            "inst_id": obj.inst_id,
            "class_id": CATEGORY_IDS[obj.asset.category],
            "category": obj.asset.category,
            "model_name": obj.asset.model_name,
            "T_world_obj": settled.physics.T_world_obj[obj.inst_id].tolist(),
            "scale": obj.metric_extents.tolist(),
            "nocs_scale": obj.asset.nocs_extents.tolist(),
            "scale_m": obj.scale_m,
            "symmetric": obj.asset.category in SYMMETRIC_CATEGORIES,
            "parameters": obj.asset.parameters,
        })
    return out


@dataclass(frozen=True)
class GenerationSummary:
    """What a generation run made, and how long it took (s)."""

    out_dir: Path
    n_frames: int
    categories: dict[str, int]
    n_distractors: int
    settle_wall_s: float
    render_s: float
    total_s: float

    @property
    def frames_per_second(self) -> float:
        return self.n_frames / max(self.total_s, 1e-9)

    def describe(self) -> str:
        cats = ", ".join(f"{n} {c}" for c, n in sorted(self.categories.items()))
        return (f"{self.out_dir}: {self.n_frames} frames, objects: {cats or 'none'}, "
                f"{self.n_distractors} distractors; settled in {self.settle_wall_s:.2f} s, "
                f"{self.frames_per_second:.1f} frames/s overall")


def generate_sequence(config: SceneConfig, out_dir: str | Path, overwrite: bool = False,
                      progress: ProgressCallback | None = None,
                      settled: SettledScene | None = None) -> GenerationSummary:
    """Generate the sequence of ``config`` into ``out_dir`` (atomically). ``settled``: the
    :func:`prepare_scene` of ``config``, if the caller already has it."""
    return generate_sensor_variants([config], [out_dir], overwrite, progress, settled)[0]


def _same_scene(a: SceneConfig, b: SceneConfig) -> bool:
    return dataclasses.replace(a, sensors=b.sensors) == b


def generate_sensor_variants(configs: list[SceneConfig], out_dirs: list[str | Path], overwrite: bool = False,
                             progress: ProgressCallback | None = None,
                             settled: SettledScene | None = None) -> list[GenerationSummary]:
    """Sequences of one scene, trajectory and seed that differ only in their ``[sensors]``.

    The scene is built and settled once, each frame rendered once per lens (and each distinct
    right view once), then measured by every variant's sensors, each drawing the same random
    streams of the seed. Every folder is written atomically; an error while rendering leaves none of them.
    """
    if not configs or len(configs) != len(out_dirs):
        raise ValueError("need one output folder per config")
    base = configs[0]
    if not all(_same_scene(c, base) for c in configs):
        raise ValueError("sensor variants must share everything but their [sensors] table")
    rigs = [SensorRig.from_config(c.sensors, c.camera.fps) for c in configs]  # validates before writing
    warps = _lens_warps(rigs, intrinsics_from_config(base))
    start = time.perf_counter()
    with contextlib.ExitStack() as stack:
        writers = [stack.enter_context(SequenceWriter(d, overwrite=overwrite)) for d in out_dirs]
        if settled is None:
            settled = prepare_scene(base)
        sources = {lens: _ViewSource(stack, settled, base, warp) for lens, warp in warps.items()}
        exposures = [CameraExposure.for_rig(rig, settled.intrinsics, base.camera.fps,
                                            sources[rig.camera.lens].rays) for rig in rigs]
        for index, T_world_cam in enumerate(settled.T_world_cam):
            for source in sources.values():
                source.start_frame(index, T_world_cam)
            for rig, writer, exposure in zip(rigs, writers, exposures):
                source = sources[rig.camera.lens]
                left_rgb, right_rgb = source.color(rig), source.right(rig)
                depth_m = source.register(rig.depth.measure(source.depth_view(rig, left_rgb, right_rgb),
                                                            sensor_rng(base.seed, "depth", index)))
                # The depth models see the rendered images (stereo matching adds its own image noise);
                # the written images are the colour camera's, each of the pair with its own draw.
                color_rgb, right_out = left_rgb, right_rgb
                if not rig.camera.is_ideal:
                    gain = exposure.gain_for(left_rgb)  # the pair shares the left camera's auto-exposure
                    color_rgb = rig.camera.apply(left_rgb, sensor_rng(base.seed, "camera", index), gain,
                                                 exposure.vignette)
                    if right_rgb is not None:
                        right_out = rig.camera.apply(right_rgb, sensor_rng(base.seed, "camera_right", index), gain,
                                                     exposure.vignette)
                writer.add_frame(index, FrameRecord(
                    color_rgb=color_rgb, depth_mm=depth_to_png_mm(depth_m), depth_gt_mm=source.depth_gt_mm,
                    mask=source.frame.inst_ids, coord_rgb=source.coord, meta_lines=source.meta, gt=source.gt,
                    right_rgb=right_out))
                for name, make_bytes in source.extra_files.items():
                    writer.add_file(name, make_bytes)
            if progress is not None:
                progress(index + 1, base.frames)
        models = scene_model_files(settled.scene)
        finals = [_finish(writer, config, rig, settled, exposure.gains, models)
                  for config, rig, writer, exposure in zip(configs, rigs, writers, exposures)]
        render_s = sum(source.render_s for source in sources.values())
    total_s = time.perf_counter() - start
    return [GenerationSummary(
        out_dir=final, n_frames=base.frames,
        categories=dict(Counter(o.asset.category for o in settled.scene.objects)),
        n_distractors=len(settled.scene.distractors), settle_wall_s=settled.physics.wall_time_s,
        render_s=render_s, total_s=total_s) for final in finals]


def _lens_warps(rigs: list[SensorRig], intrinsics: Intrinsics) -> dict:
    """Each distinct lens of the rigs -> its LensWarp (None -> None: the pinhole camera); a lens that
    folds the image is a ConfigError."""
    warps = {}
    for rig in rigs:
        lens = rig.camera.lens
        if lens not in warps:
            try:
                warps[lens] = None if lens is None else LensWarp.build(intrinsics, lens)
            except ValueError as exc:
                raise ConfigError(f"{CAMERA_KEY}: {exc}") from None
    return warps


class _ViewSource:
    """The renders of one camera geometry, frame after frame: the pinhole camera itself, or a
    lens's pinhole canvas resampled into its distorted image (:mod:`sim.render.lens_warp`). Ground
    truth (depth, ids, NOCS) is that of the written image; the depth models measure on the
    rendered (pinhole) images and their depth is registered into the written image, as a depth
    camera's depth is aligned to a colour camera with a lens. Renders are cached per frame, so
    variants that share a lens, a baseline or a shutter share them."""

    def __init__(self, stack: contextlib.ExitStack, settled: SettledScene, base: SceneConfig, warp: LensWarp | None):
        self.settled, self.base, self.warp = settled, base, warp
        self.render_intrinsics = settled.intrinsics if warp is None else warp.canvas
        self.rays = None if warp is None else warp.rays
        self.renderer = stack.enter_context(SceneRenderer(
            settled.scene, settled.physics.T_world_obj, settled.physics.T_world_distractor, self.render_intrinsics,
            blur_sigma_px=base.render.blur_sigma_px, znear_m=base.render.znear_m, zfar_m=base.render.zfar_m,
            floor_rng=np.random.default_rng(np.random.SeedSequence(base.seed, spawn_key=(0x666C,)))))
        self.render_s = 0.0
        I = settled.intrinsics
        self.flow_camera = (FlowCamera(I.K, I.width, I.height) if warp is None
                            else FlowCamera(I.K, I.width, I.height, warp.lens, warp.rays))
        self._previous = None  # (index, depth_m, T_world_cam) of the last frame, for the flow

    def _timed(self, fn, *args):
        t0 = time.perf_counter()
        out = fn(*args)
        self.render_s += time.perf_counter() - t0
        return out

    def _out(self, rgb: np.ndarray) -> np.ndarray:
        return rgb if self.warp is None else self.warp.color(rgb)

    def start_frame(self, index: int, T_world_cam: np.ndarray) -> None:
        """Render frame ``index`` and its ground truth (coord, meta, gt, depth_gt_mm of the written image)."""
        self.index, self.T_world_cam = index, T_world_cam
        self.rendered = self._timed(self.renderer.render, T_world_cam)
        if self.warp is None:
            self.frame = self.rendered
        else:
            self.frame = RenderedFrame(color_rgb=self.warp.color(self.rendered.color_rgb),
                                       depth_m=self.warp.nearest(self.rendered.depth_m),
                                       inst_ids=self.warp.nearest(self.rendered.inst_ids, BACKGROUND_ID))
        settled = self.settled
        self.coord, self.meta, self.gt = view_ground_truth(
            settled.scene, settled.physics.T_world_obj, settled.intrinsics.K, self.frame, T_world_cam,
            self.base.render.handle_min_pixels, frame_rng(self.base.seed, index), self.rays)
        self.gt["image_path"] = frame_stem(index)
        self.depth_gt_mm = depth_to_png_mm(self.frame.depth_m)
        self.extra_files = self._optional_ground_truth(index, T_world_cam)
        self._right_renders: dict[float, np.ndarray] = {}
        self._shuttered: dict[tuple, np.ndarray] = {}

    def _optional_ground_truth(self, index: int, T_world_cam: np.ndarray) -> dict:
        """{file name: () -> bytes} of the frame's ``[render] ground_truth`` outputs, encoded once
        however many variants write them: its normals; its backward flow and the previous frame's
        forward flow (each frame's forward flow is known once the next one is rendered; the last
        frame's and the first frame's backward flow are written with no valid pixel)."""
        wanted, stem, files = self.base.render.ground_truth, frame_stem(index), {}
        if "normals" in wanted:
            normals = self._timed(self.renderer.render_normals, T_world_cam)
            normals = normals if self.warp is None else self.warp.nearest(normals)
            files[f"{stem}_normals.png"] = functools.cache(lambda: encode_normals_png(normals))
        if "flow" in wanted:
            depth = self.frame.depth_m
            no_flow = functools.cache(lambda: encode_flow_png(np.zeros(depth.shape + (2,), np.float32),
                                                              np.zeros(depth.shape, bool)))
            if self._previous is None:
                files[f"{stem}_flow_bwd.png"] = no_flow
            else:
                prev_index, prev_depth, prev_T = self._previous
                forward = optical_flow(prev_depth, depth, prev_T, T_world_cam, self.flow_camera)
                backward = optical_flow(depth, prev_depth, T_world_cam, prev_T, self.flow_camera)
                files[f"{frame_stem(prev_index)}_flow_fwd.png"] = functools.cache(
                    lambda: encode_flow_png(forward.flow_px, forward.valid))
                files[f"{stem}_flow_bwd.png"] = functools.cache(lambda: encode_flow_png(backward.flow_px, backward.valid))
            if index == self.settled.T_world_cam.shape[0] - 1:
                files[f"{stem}_flow_fwd.png"] = no_flow
            self._previous = (index, depth, T_world_cam)
        return files

    def _right_render(self, rig: SensorRig) -> np.ndarray | None:
        """The right camera's instantaneous pinhole render (None without stereo)."""
        if rig.T_left_right is None:
            return None
        if rig.baseline_m not in self._right_renders:
            self._right_renders[rig.baseline_m] = self._timed(self.renderer.render_color,
                                                              self.T_world_cam @ rig.T_left_right)
        return self._right_renders[rig.baseline_m]

    def color(self, rig: SensorRig) -> np.ndarray:
        """The left image as the rig's lens and shutter form it (before the sensor model)."""
        if rig.exposure_s > 0 or rig.readout_s > 0:
            return self._shutter(rig, None)
        return self.frame.color_rgb

    def right(self, rig: SensorRig) -> np.ndarray | None:
        """The right image likewise (None without stereo)."""
        if rig.T_left_right is None:
            return None
        if rig.exposure_s > 0 or rig.readout_s > 0:
            return self._shutter(rig, rig.T_left_right)
        return self._out(self._right_render(rig))

    def _shutter(self, rig: SensorRig, T_left_right: np.ndarray | None) -> np.ndarray:
        """The frame through the rig's shutter: blurred over its exposure, rows read out over its
        readout (the right camera of the pair when ``T_left_right`` is given), once per shutter
        and camera for all variants."""
        params = rig.camera.params
        key = (params.exposure_s, params.readout_s, params.blur_step_px,
               None if T_left_right is None else rig.baseline_m)
        if key not in self._shuttered:
            offset = np.eye(4) if T_left_right is None else T_left_right
            trajectory = self.settled.trajectory

            def pose_at(times):
                return trajectory.T_world_cam(np.asarray(times, dtype=np.float64)).reshape(-1, 4, 4) @ offset

            def render_color(T):
                return self._out(self.renderer.render_color(T))

            t_s = float(self.settled.timestamps_s[self.index])
            self._shuttered[key], n = self._timed(
                rolling_shutter_color, render_color, pose_at, t_s, params.exposure_s, params.readout_s,
                self.render_intrinsics.K, self.rendered.depth_m, params.blur_step_px)
            log.debug("frame %d: %d sub-frame renders", self.index, n)
        return self._shuttered[key]

    def depth_view(self, rig: SensorRig, left_rgb: np.ndarray, right_rgb: np.ndarray | None) -> DepthView:
        """What the rig's depth model measures: the written pair on a pinhole camera; with a lens,
        the instantaneous pinhole renders of the canvas (a rectified pair, as a stereo camera's
        depth is matched on rectified images)."""
        if self.warp is None:
            return DepthView(self.rendered.depth_m, left_rgb, self.settled.intrinsics, right_rgb, rig.baseline_m)
        return DepthView(self.rendered.depth_m, self.rendered.color_rgb, self.render_intrinsics,
                         self._right_render(rig), rig.baseline_m)

    def register(self, depth_m: np.ndarray) -> np.ndarray:
        """Measured depth of :meth:`depth_view` -> in the written image (nearest pixel through the lens)."""
        return depth_m if self.warp is None else self.warp.nearest(depth_m)


def _shutter_entry(rig: SensorRig, height: int) -> dict:
    """sequence.json "shutter" of a camera with an exposure or a rolling readout (nothing otherwise,
    so the ideal camera's sequences stay byte-identical): what the frame's time and pose refer to."""
    if rig.exposure_s <= 0 and rig.readout_s <= 0:
        return {}
    return {"shutter": {"exposure_s": rig.exposure_s, "readout_s": rig.readout_s,
                        "line_delay_s": line_delay_s(rig.readout_s, height),
                        "kind": "rolling" if rig.readout_s > 0 else "global",
                        "pose_time": "a frame's timestamp and pose are its first row's at the middle of its "
                                     "exposure; row r is exposed over t + r * line_delay_s +- exposure_s / 2"}}


def ground_truth_entry(outputs: tuple[str, ...]) -> dict:
    """sequence.json "ground_truth": the optional per-frame outputs and their encodings."""
    entry = {}
    if "flow" in outputs:
        entry["flow"] = {"files": "NNNN_flow_fwd.png: frame N to N+1; NNNN_flow_bwd.png: frame N to N-1 "
                                  "(the last frame's forward and the first frame's backward flow have no valid pixel)",
                         "encoding": "KITTI 2015 16-bit RGB: u = (R - 32768) / 64, v = (G - 32768) / 64 px, "
                                     "B = 1 where the point is visible in the other frame",
                         "of": "the ground-truth geometry (depth_gt, mask, coord) at the frames' poses"}
    if "normals" in outputs:
        entry["normals"] = {"files": "NNNN_normals.png",
                            "encoding": "16-bit RGB: n = C / 32767.5 - 1, unit normals in the OpenCV camera frame "
                                        "(x right, y down, z forward), (0, 0, 0) where there is no surface"}
    return entry


def _finish(writer: SequenceWriter, config: SceneConfig, rig: SensorRig, settled: SettledScene,
            exposure_gains: list[float] | None = None, models: dict[str, bytes] | None = None) -> Path:
    """sequence.json, IMU files, the object models (:func:`scene_model_files`) and the rest of the
    sequence-level files; commits the folder."""
    imu = rig.simulate_imu(settled.trajectory, float(settled.timestamps_s[-1]), config.seed) if rig.imu else None
    timestamps = reported_timestamps(settled.timestamps_s, rig.camera.params, sensor_rng(config.seed, "camera_clock"))
    lens_entry = {} if rig.camera.lens is None else rig.camera.lens.to_dict()  # the lens beside K (none: pinhole)
    sequence = {
        "schema": SCHEMA,
        "generator": {"name": "mvrope-sim", "version": mvrope.__version__},
        "seed": config.seed,
        "scene": config.to_dict(),
        "intrinsics": {**reported_intrinsics(settled.intrinsics, rig.camera.params).to_dict(), **lens_entry},
        **({"intrinsics_true": {**settled.intrinsics.to_dict(), **lens_entry}}
           if has_calibration_error(rig.camera.params) else {}),
        "depth_scale": DEPTH_SCALE,
        "timestamps": timestamps.tolist(),
        **({"timestamps_true": settled.timestamps_s.tolist()} if has_clock_error(rig.camera.params) else {}),
        "sensors": {"rgb": {"blur_sigma_px": config.render.blur_sigma_px}, **_shutter_entry(rig, config.camera.height),
                    **rig.describe(imu)},
        **({"exposure_gains": list(exposure_gains)} if exposure_gains else {}),
        **({"ground_truth": ground_truth_entry(config.render.ground_truth)} if config.render.ground_truth else {}),
        "physics": {"settled": settled.physics.settled, "sim_time_s": settled.physics.sim_time_s,
                    "max_penetration_m": settled.physics.max_penetration_m},
    }
    extra_files = dict(scene_model_files(settled.scene) if models is None else models)
    if rig.T_left_right is not None:
        sequence["T_left_right"] = rig.T_left_right.tolist()
    if imu is not None:
        sequence["T_cam_imu"] = rig.T_cam_imu.tolist()
        extra_files["imu.csv"] = format_imu_csv(imu.measured).encode()
        extra_files["imu_gt.csv"] = format_imu_csv(imu.truth).encode()
    return writer.finish(sequence, timestamps, settled.T_world_cam, objects_json(settled), extra_files)
