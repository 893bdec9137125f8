"""From a scene configuration to a sequence folder with exact ground truth.

scene config -> ``scenes.build.build_scene`` -> ``sim.physics.settle`` -> ``sim.trajectory`` ->
``sim.render`` (colour, depth, ids in one pass; NOCS from geometry) -> ``sim.sensors`` (depth model,
right view, IMU, the colour camera's sensor model) -> ``mvrope.io`` writer.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

import mvrope
from mvrope.geometry.transforms import invert_transform
from mvrope.io.imu_csv import format_imu_csv
from mvrope.io.sequence_folder import (DEPTH_SCALE, SCHEMA, FrameRecord, SequenceWriter,
                                       depth_to_png_mm, frame_stem)
from mvrope.types import CATEGORY_IDS, SYMMETRIC_CATEGORIES, Intrinsics
from scenes.build import build_scene
from scenes.scene import Scene
from sim.config import SceneConfig
from sim.physics import SettleResult, settle
from sim.render.nocs_map import coord_image, handle_pixel_count, object_pixels_canonical
from sim.render.scene_renderer import RenderedFrame, SceneRenderer
from sim.sensors import DepthView, SensorRig, sensor_rng
from sim.sensors.calibration_error import has_calibration_error, reported_intrinsics
from sim.sensors.camera_clock import has_clock_error, reported_timestamps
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


def frame_ground_truth(settled: SettledScene, rendered: RenderedFrame, T_world_cam: np.ndarray,
                       handle_min_pixels: int, rng: np.random.Generator) -> tuple[np.ndarray, tuple[str, ...], dict]:
    """(coord image, meta lines, gt dict) of one rendered frame; instances = those in the mask.
    ``rng`` draws the coord image's rounding dither."""
    return view_ground_truth(settled.scene, settled.physics.T_world_obj, settled.intrinsics.K, rendered,
                             T_world_cam, handle_min_pixels, rng)


def view_ground_truth(scene: Scene, T_world_obj: dict[int, np.ndarray], K: np.ndarray, rendered: RenderedFrame,
                      T_world_cam: np.ndarray, handle_min_pixels: int,
                      rng: np.random.Generator) -> tuple[np.ndarray, tuple[str, ...], dict]:
    """:func:`frame_ground_truth` of a view of ``scene`` (objects at ``T_world_obj``) through a
    camera ``K`` (3x3) of its own."""
    objects = {o.inst_id: o for o in scene.objects}
    T_cam_world = invert_transform(T_world_cam)
    T_cam_obj = {i: T_cam_world @ T_world_obj[i] for i in objects}
    pixels = object_pixels_canonical(rendered.depth_m, rendered.inst_ids, K,
                                     T_cam_obj, {i: o.scale_m for i, o in objects.items()})
    visible = pixels.visible_ids()  # every rendered surface has depth, so these are the mask's ids
    meta, class_ids, RTs, scales, handles = [], [], [], [], []
    for i in visible:
        obj = objects[i]
        meta.append(f"{i} {CATEGORY_IDS[obj.asset.category]} {obj.asset.model_name}")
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
    return coord_image(pixels, *rendered.depth_m.shape, rng), tuple(meta), gt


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

    The scene is built and settled once, each frame rendered once (and each distinct right view
    once), then measured by every variant's sensors, each drawing the same random streams of the
    seed. Every folder is written atomically; an error while rendering leaves none of them.
    """
    if not configs or len(configs) != len(out_dirs):
        raise ValueError("need one output folder per config")
    base = configs[0]
    if not all(_same_scene(c, base) for c in configs):
        raise ValueError("sensor variants must share everything but their [sensors] table")
    rigs = [SensorRig.from_config(c.sensors, c.camera.fps) for c in configs]  # validates before writing
    start = time.perf_counter()
    with contextlib.ExitStack() as stack:
        writers = [stack.enter_context(SequenceWriter(d, overwrite=overwrite)) for d in out_dirs]
        if settled is None:
            settled = prepare_scene(base)
        renderer = stack.enter_context(SceneRenderer(
            settled.scene, settled.physics.T_world_obj, settled.physics.T_world_distractor, settled.intrinsics,
            blur_sigma_px=base.render.blur_sigma_px, znear_m=base.render.znear_m, zfar_m=base.render.zfar_m,
            floor_rng=np.random.default_rng(np.random.SeedSequence(base.seed, spawn_key=(0x666C,)))))
        render_s = 0.0
        exposures = [CameraExposure.for_rig(rig, settled.intrinsics, base.camera.fps) for rig in rigs]
        for index, T_world_cam in enumerate(settled.T_world_cam):
            t0 = time.perf_counter()
            rendered = renderer.render(T_world_cam)
            render_s += time.perf_counter() - t0
            coord, meta, gt = frame_ground_truth(settled, rendered, T_world_cam, base.render.handle_min_pixels,
                                                 frame_rng(base.seed, index))
            gt["image_path"] = frame_stem(index)
            depth_gt_mm = depth_to_png_mm(rendered.depth_m)
            right_views: dict[float, np.ndarray] = {}
            blurred: dict[tuple, np.ndarray] = {}
            for rig, writer, exposure in zip(rigs, writers, exposures):
                right_rgb = None
                if rig.T_left_right is not None:
                    if rig.baseline_m not in right_views:
                        t0 = time.perf_counter()
                        right_views[rig.baseline_m] = renderer.render_color(T_world_cam @ rig.T_left_right)
                        render_s += time.perf_counter() - t0
                    right_rgb = right_views[rig.baseline_m]
                left_rgb = rendered.color_rgb
                if rig.exposure_s > 0 or rig.readout_s > 0:  # motion blur, rolling shutter: sub-frame renders
                    t0 = time.perf_counter()
                    left_rgb = _blurred(blurred, renderer, settled, index, rig, rendered.depth_m, None)
                    if right_rgb is not None:
                        right_rgb = _blurred(blurred, renderer, settled, index, rig, rendered.depth_m, rig.T_left_right)
                    render_s += time.perf_counter() - t0
                view = DepthView(rendered.depth_m, left_rgb, settled.intrinsics, right_rgb, rig.baseline_m)
                depth_m = rig.depth.measure(view, sensor_rng(base.seed, "depth", index))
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
                    color_rgb=color_rgb, depth_mm=depth_to_png_mm(depth_m), depth_gt_mm=depth_gt_mm,
                    mask=rendered.inst_ids, coord_rgb=coord, meta_lines=meta, gt=gt, right_rgb=right_out))
            if progress is not None:
                progress(index + 1, base.frames)
        finals = [_finish(writer, config, rig, settled, exposure.gains)
                  for config, rig, writer, exposure in zip(configs, rigs, writers, exposures)]
    total_s = time.perf_counter() - start
    return [GenerationSummary(
        out_dir=final, n_frames=base.frames,
        categories=dict(Counter(o.asset.category for o in settled.scene.objects)),
        n_distractors=len(settled.scene.distractors), settle_wall_s=settled.physics.wall_time_s,
        render_s=render_s, total_s=total_s) for final in finals]


def _blurred(cache: dict, renderer: SceneRenderer, settled: SettledScene, index: int, rig: SensorRig,
             depth_m: np.ndarray, T_left_right: np.ndarray | None) -> np.ndarray:
    """Frame ``index``'s colour image through the rig's shutter: blurred over its exposure, rows read
    out over its readout (the right camera of the pair when ``T_left_right`` is given), once per
    shutter and camera for all variants."""
    params = rig.camera.params
    key = (params.exposure_s, params.readout_s, params.blur_step_px, None if T_left_right is None else rig.baseline_m)
    if key not in cache:
        offset = np.eye(4) if T_left_right is None else T_left_right

        def pose_at(times):
            return settled.trajectory.T_world_cam(np.asarray(times, dtype=np.float64)).reshape(-1, 4, 4) @ offset

        cache[key], n = rolling_shutter_color(renderer.render_color, pose_at, float(settled.timestamps_s[index]),
                                              params.exposure_s, params.readout_s, settled.intrinsics.K, depth_m,
                                              params.blur_step_px)
        log.debug("frame %d: %d sub-frame renders", index, n)
    return cache[key]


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


def _finish(writer: SequenceWriter, config: SceneConfig, rig: SensorRig, settled: SettledScene,
            exposure_gains: list[float] | None = None) -> Path:
    """sequence.json, IMU files and the rest of the sequence-level files; commits the folder."""
    imu = rig.simulate_imu(settled.trajectory, float(settled.timestamps_s[-1]), config.seed) if rig.imu else None
    timestamps = reported_timestamps(settled.timestamps_s, rig.camera.params, sensor_rng(config.seed, "camera_clock"))
    sequence = {
        "schema": SCHEMA,
        "generator": {"name": "mvrope-sim", "version": mvrope.__version__},
        "seed": config.seed,
        "scene": config.to_dict(),
        "intrinsics": reported_intrinsics(settled.intrinsics, rig.camera.params).to_dict(),
        **({"intrinsics_true": settled.intrinsics.to_dict()}
           if has_calibration_error(rig.camera.params) else {}),
        "depth_scale": DEPTH_SCALE,
        "timestamps": timestamps.tolist(),
        **({"timestamps_true": settled.timestamps_s.tolist()} if has_clock_error(rig.camera.params) else {}),
        "sensors": {"rgb": {"blur_sigma_px": config.render.blur_sigma_px}, **_shutter_entry(rig, config.camera.height),
                    **rig.describe(imu)},
        **({"exposure_gains": list(exposure_gains)} if exposure_gains else {}),
        "physics": {"settled": settled.physics.settled, "sim_time_s": settled.physics.sim_time_s,
                    "max_penetration_m": settled.physics.max_penetration_m},
    }
    extra_files = {}
    if rig.T_left_right is not None:
        sequence["T_left_right"] = rig.T_left_right.tolist()
    if imu is not None:
        sequence["T_cam_imu"] = rig.T_cam_imu.tolist()
        extra_files["imu.csv"] = format_imu_csv(imu.measured).encode()
        extra_files["imu_gt.csv"] = format_imu_csv(imu.truth).encode()
    return writer.finish(sequence, timestamps, settled.T_world_cam, objects_json(settled), extra_files)
