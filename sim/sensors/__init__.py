"""Sensor models of the generator: depth presets, the stereo pair, the IMU (issue 3), the colour
camera's photometric model (issue 15).

Registry: ``DEPTH_MODELS`` maps a preset name (``[sensors] depth``, ``--depth-sensor``) to its model
class and parameter dataclass (whose defaults are the preset); ``IMU_PRESETS`` maps an IMU preset
to its parameters; ``CAMERA_PRESETS`` maps a colour camera preset (``[sensors.camera] model``,
``--camera``) to its parameters. :class:`SensorRig` is what the generator uses: built from a scene config,
validated against the camera, and described in sequence.json.

Randomness: every sensor draws from its own stream of the sequence seed (:func:`sensor_rng`),
never from the NOCS dither's or a global one, so a sequence is reproducible from its seed and
sequences that differ only in a sensor parameter share scene, trajectory and random numbers.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from mvrope.errors import ConfigError
from sim.sensors.camera_model import (CAMERA_KEY, CAMERA_PRESETS, IDEAL_CAMERA, CameraModel,
                                      CameraModelParams)
from sim.sensors.depth_model import DepthModel, DepthView, IdealDepth, IdealParams
from sim.sensors.depth_structured_light import StructuredLightDepth, StructuredLightParams
from sim.sensors.depth_tof import TofDepth, TofParams
from sim.sensors.imu_model import (GRAVITY_WORLD, IMU_KEY, IMU_PRESETS, IMU_SOURCES, T_CAM_IMU_DEFAULT, ImuParams,
                                   ImuSimulation, simulate_imu)
from sim.sensors.stereo_matching import StereoDepth, StereoParams

DEPTH_MODELS: dict[str, tuple[type[DepthModel], type]] = {
    "ideal": (IdealDepth, IdealParams),
    "structure": (StructuredLightDepth, StructuredLightParams),
    "kinect": (TofDepth, TofParams),
    "zed": (StereoDepth, StereoParams),
}

_STREAMS = {"depth": 0x6470, "imu": 0x696D, "camera": 0x6361, "camera_right": 0x6372,
            "camera_clock": 0x636B}  # "dp", "im", "ca", "cr", "ck"
_SENSOR_KEY = 0x73656E73  # "sens"


def sensor_rng(seed: int, stream: str, index: int = 0) -> np.random.Generator:
    """The random stream of sensor ``stream`` ("depth", "imu", "camera" for the colour image,
    "camera_right" for the stereo pair's right image, "camera_clock" for the frame times' jitter) for
        frame ``index`` of a sequence."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(_SENSOR_KEY, _STREAMS[stream], index)))


def resolve_depth_params(sensors):
    """The chosen depth preset's parameters with the ``[sensors.depth_params]`` overrides applied."""
    _, params_cls = DEPTH_MODELS[sensors.depth]
    given = sensors.depth_params.given()
    names = {f.name for f in dataclasses.fields(params_cls)}
    for key in given:
        if key not in names:
            known = ", ".join(sorted(names)) or "none"
            raise ConfigError(f"sensors.depth_params.{key}: not a parameter of the {sensors.depth!r} depth model "
                              f"(its parameters: {known})")
    return params_cls(**given)


def resolve_imu_params(sensors) -> ImuParams | None:
    """The chosen IMU preset's parameters with the ``[sensors.imu_params]`` overrides; None without IMU."""
    given = sensors.imu_params.given()
    if sensors.imu == "none":
        if given:
            raise ConfigError(f"sensors.imu_params.{next(iter(given))}: set, but sensors.imu is 'none'")
        return None
    return dataclasses.replace(IMU_PRESETS[sensors.imu], **given)


def resolve_camera_params(sensors) -> CameraModelParams | None:
    """The chosen colour camera preset's parameters with the ``[sensors.camera]`` overrides; None for
    the ideal camera. An override that only matters with a switch that is off (``jpeg_quality``
    without ``jpeg``, ``demosaic`` without ``bayer``, ``gamma`` without ``tone_curve = "gamma"``) is a
    ConfigError rather than a silent no-op."""
    table = sensors.camera
    given = table.given()
    if table.model == "ideal":
        if given:
            raise ConfigError(f"{CAMERA_KEY}.{next(iter(given))}: set, but {CAMERA_KEY}.model is 'ideal' "
                              f"(the ideal camera has no parameters)")
        return None
    params = dataclasses.replace(CAMERA_PRESETS[table.model], **given)
    for key, needs, on in (("jpeg_quality", "jpeg", params.jpeg), ("demosaic", "bayer", params.bayer),
                           ("gamma", "tone_curve = 'gamma'", params.tone_curve == "gamma")):
        if key in given and not on:
            raise ConfigError(f"{CAMERA_KEY}.{key}: set, but has no effect without {needs}")
    return params


def make_camera_model(sensors) -> CameraModel:
    params = resolve_camera_params(sensors)
    return IDEAL_CAMERA if params is None else CameraModel(sensors.camera.model, params)


def make_depth_model(sensors) -> DepthModel:
    model_cls, _ = DEPTH_MODELS[sensors.depth]
    return model_cls(resolve_depth_params(sensors))


def stereo_extrinsic(baseline_m: float) -> np.ndarray:
    """T_left_right (4, 4): the right camera at +baseline_m along the left camera's x axis, same axes."""
    T = np.eye(4)
    T[0, 3] = baseline_m
    return T


@dataclass(frozen=True)
class SensorRig:
    """The sensors of one sequence.

    depth : the depth model; T_left_right : (4, 4) right-to-left extrinsic or None (no stereo);
    imu : IMU parameters or None; T_cam_imu : (4, 4) IMU-to-camera extrinsic or None; imu_preset : name;
    camera : the colour camera's photometric model (both images of a stereo pair)
    """

    depth: DepthModel
    T_left_right: np.ndarray | None
    imu: ImuParams | None
    T_cam_imu: np.ndarray | None
    imu_preset: str = "none"
    camera: CameraModel = IDEAL_CAMERA

    @classmethod
    def from_config(cls, sensors, camera_fps: float) -> "SensorRig":
        """Build from a :class:`sim.sensors.config.SensorsConfig`; an IMU slower than the camera is a
        ConfigError."""
        imu = resolve_imu_params(sensors)
        if imu is not None and imu.rate_hz < camera_fps:
            raise ConfigError(f"{IMU_KEY}.rate_hz: {imu.rate_hz:g} Hz is below the camera's {camera_fps:g} fps")
        camera = make_camera_model(sensors)
        if camera.params is not None:
            if camera.params.timestamp_jitter_s > 0.1 / camera_fps:
                raise ConfigError(f"{CAMERA_KEY}.timestamp_jitter_s: {camera.params.timestamp_jitter_s:g} s is above a "
                                  f"tenth of the frame period of {camera_fps:g} fps: it could reorder frames")
            for key in ("exposure_s", "readout_s"):
                if getattr(camera.params, key) > 1.0 / camera_fps:
                    raise ConfigError(f"{CAMERA_KEY}.{key}: {getattr(camera.params, key):g} s is longer than the "
                                      f"frame period of {camera_fps:g} fps ({1.0 / camera_fps:.4g} s)")
        return cls(depth=make_depth_model(sensors),
                   T_left_right=stereo_extrinsic(sensors.stereo_baseline_m) if sensors.writes_stereo else None,
                   imu=imu, T_cam_imu=T_CAM_IMU_DEFAULT.copy() if imu is not None else None,
                   imu_preset=sensors.imu, camera=camera)

    @property
    def exposure_s(self) -> float:
        """The colour camera's exposure (s); 0 for an instantaneous shutter (no motion blur)."""
        return 0.0 if self.camera.params is None else self.camera.params.exposure_s

    @property
    def readout_s(self) -> float:
        """The colour camera's rolling-shutter readout (s); 0 for a global shutter."""
        return 0.0 if self.camera.params is None else self.camera.params.readout_s

    @property
    def baseline_m(self) -> float:
        return 0.0 if self.T_left_right is None else float(self.T_left_right[0, 3])

    def simulate_imu(self, trajectory, t_end_s: float, seed: int) -> ImuSimulation:
        return simulate_imu(trajectory, self.T_cam_imu, self.imu, t_end_s, sensor_rng(seed, "imu"))

    def describe(self, imu: ImuSimulation | None = None) -> dict:
        """sequence.json "sensors" entries (besides "rgb") for this rig; "camera" only when the colour
        camera is not the ideal one (whose sequences stay byte-identical to those made before it)."""
        out = {"depth": self.depth.describe()}
        if not self.camera.is_ideal:
            out["camera"] = self.camera.describe()
        if self.T_left_right is not None:
            out["stereo"] = {"baseline_m": self.baseline_m, "right": "NNNN_right.png",
                             "source": "ZED 2 datasheet baseline 120 mm (default); rectified pair, "
                                       "right camera = left intrinsics"}
        if self.imu is not None:
            entry = {"preset": self.imu_preset, "params": dataclasses.asdict(self.imu),
                     "source": IMU_SOURCES[self.imu_preset],
                     "gravity_world_m_s2": GRAVITY_WORLD.tolist(), "files": ["imu.csv", "imu_gt.csv"]}
            if imu is not None:
                entry["initial_bias"] = {"gyro_rad_s": imu.gyro_bias_rad_s[0].tolist(),
                                         "accel_m_s2": imu.accel_bias_m_s2[0].tolist()}
            out["imu"] = entry
        return out


__all__ = ["CAMERA_PRESETS", "DEPTH_MODELS", "IMU_PRESETS", "CameraModel", "CameraModelParams", "DepthModel",
           "DepthView", "ImuParams", "ImuSimulation", "SensorRig", "make_camera_model", "make_depth_model",
           "resolve_camera_params", "resolve_depth_params", "resolve_imu_params", "sensor_rng", "simulate_imu",
           "stereo_extrinsic"]
