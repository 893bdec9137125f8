"""The ``[sensors]`` table of the scene TOML: which depth, stereo, IMU and colour camera models a
sequence gets.

```toml
[sensors]
depth = "structure"          # ideal | structure | kinect | zed
stereo = true                # also write NNNN_right.png (always on with depth = "zed")
stereo_baseline_m = 0.12     # right camera at +x of the left (colour) camera
imu = "euroc"                # none | euroc | tumvi | ideal
[sensors.depth_params]       # optional: override numbers of the chosen depth preset
noise_scale = 2.0
[sensors.imu_params]         # optional: override numbers of the chosen IMU preset
rate_hz = 400.0
[sensors.camera]             # optional: the colour camera's photometric model (default: ideal)
model = "d435"               # ideal | d435 | zed2 | phone
read_noise_e = 3.0           # optional: override numbers of the chosen camera preset
jpeg = true
jpeg_quality = 80
distortion_model = "radtan"  # none | radtan (k1 k2 p1 p2 [k3]) | equidistant (k1 k2 k3 k4)
distortion_coeffs = [0.1, -0.2, 0.0, 0.0, 0.1]
```

An override that is not a parameter of the chosen model is a :class:`ConfigError` naming the key.
The override tables list every parameter of every model, each ``None`` (= the preset's value);
``sim.sensors`` checks that they match the models' parameter dataclasses.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from mvrope.errors import ConfigError
from sim.sensors import resolve_camera_params, resolve_depth_params, resolve_imu_params
from sim.sensors.camera_model import CAMERA_KEY, CAMERA_MODEL_NAMES

DEPTH_MODEL_NAMES: tuple[str, ...] = ("ideal", "structure", "kinect", "zed")
IMU_PRESET_NAMES: tuple[str, ...] = ("none", "euroc", "tumvi", "ideal")
ZED_BASELINE_M = 0.12
"""Stereo baseline of the ZED 2 (Stereolabs ZED 2 datasheet: 120 mm)."""


@dataclass(frozen=True)
class DepthParamsTable:
    """``[sensors.depth_params]``: overrides of the depth preset; None keeps the preset's value.

    Common: noise_scale, dropout_prob, min_range_m, max_range_m, edge_jump_rel. Structured light:
    focal_px, baseline_m, subpixel_steps, disparity_noise_px, max_incidence_deg, edge_invalid_px,
    projector_shadow. Time of flight: sigma_ref_m, reflectivity_ref, max_noise_m, flying_pixel_prob,
    multipath_radius_px, multipath_gain, multipath_max_m. Stereo: block_size, uniqueness_ratio,
    speckle_window_px, speckle_range_px, disp12_max_diff_px, image_noise_dn. Units as in each model.
    """

    noise_scale: float | None = None
    dropout_prob: float | None = None
    min_range_m: float | None = None
    max_range_m: float | None = None
    edge_jump_rel: float | None = None
    focal_px: float | None = None
    baseline_m: float | None = None
    subpixel_steps: int | None = None
    disparity_noise_px: float | None = None
    max_incidence_deg: float | None = None
    edge_invalid_px: int | None = None
    projector_shadow: bool | None = None
    sigma_ref_m: float | None = None
    reflectivity_ref: float | None = None
    max_noise_m: float | None = None
    flying_pixel_prob: float | None = None
    multipath_radius_px: float | None = None
    multipath_gain: float | None = None
    multipath_max_m: float | None = None
    block_size: int | None = None
    uniqueness_ratio: int | None = None
    speckle_window_px: int | None = None
    speckle_range_px: int | None = None
    disp12_max_diff_px: int | None = None
    image_noise_dn: float | None = None

    def given(self) -> dict:
        """The overrides that are set: name -> value."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if getattr(self, f.name) is not None}


@dataclass(frozen=True)
class ImuParamsTable:
    """``[sensors.imu_params]``: overrides of the IMU preset (rate_hz, noise densities, bias
    random walks, turn-on bias sigmas, noise_scale); None keeps the preset's value."""

    rate_hz: float | None = None
    gyro_noise_density: float | None = None
    gyro_random_walk: float | None = None
    accel_noise_density: float | None = None
    accel_random_walk: float | None = None
    gyro_bias_sigma: float | None = None
    accel_bias_sigma: float | None = None
    noise_scale: float | None = None

    def given(self) -> dict:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if getattr(self, f.name) is not None}


@dataclass(frozen=True)
class CameraTable:
    """``[sensors.camera]``: the colour camera preset (``model``) and overrides of its parameters;
    None keeps the preset's value. Parameters and units as in
    :class:`sim.sensors.camera_model.CameraModelParams`: full_well_e, read_noise_e (electrons), gain,
    adc_bits, bayer, demosaic, tone_curve, gamma, jpeg, jpeg_quality, exposure_s (s), blur_step_px, readout_s (s), focal_error_rel,
    cx_error_px, cy_error_px, time_offset_s (s), timestamp_jitter_s (s), vignetting, auto_exposure,
    ae_target, ae_time_constant_s (s), distortion_model, distortion_coeffs.
    """

    model: str = "ideal"
    full_well_e: float | None = None
    read_noise_e: float | None = None
    gain: float | None = None
    adc_bits: int | None = None
    bayer: bool | None = None
    demosaic: str | None = None
    tone_curve: str | None = None
    gamma: float | None = None
    jpeg: bool | None = None
    jpeg_quality: int | None = None
    exposure_s: float | None = None
    blur_step_px: float | None = None
    readout_s: float | None = None
    focal_error_rel: float | None = None
    cx_error_px: float | None = None
    cy_error_px: float | None = None
    time_offset_s: float | None = None
    timestamp_jitter_s: float | None = None
    vignetting: float | None = None
    auto_exposure: bool | None = None
    ae_target: float | None = None
    ae_time_constant_s: float | None = None
    distortion_model: str | None = None
    distortion_coeffs: tuple[float, ...] | None = None

    def given(self) -> dict:
        """The parameter overrides that are set: name -> value (``model`` is not one)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if f.name != "model" and getattr(self, f.name) is not None}

    @property
    def is_default(self) -> bool:
        """The ideal camera with nothing set: what an absent table means."""
        return self == CameraTable()


@dataclass(frozen=True)
class SensorsConfig:
    """The sensors of a generated sequence (see the module docstring for the TOML form)."""

    depth: str = "ideal"
    stereo: bool = False
    stereo_baseline_m: float = ZED_BASELINE_M
    imu: str = "none"
    depth_params: DepthParamsTable = field(default_factory=DepthParamsTable)
    imu_params: ImuParamsTable = field(default_factory=ImuParamsTable)
    camera: CameraTable = field(default_factory=CameraTable)

    def __post_init__(self):
        if self.depth not in DEPTH_MODEL_NAMES:
            raise ConfigError(f"sensors.depth: expected one of {', '.join(DEPTH_MODEL_NAMES)}, got {self.depth!r}")
        if self.imu not in IMU_PRESET_NAMES:
            raise ConfigError(f"sensors.imu: expected one of {', '.join(IMU_PRESET_NAMES)}, got {self.imu!r}")
        if self.camera.model not in CAMERA_MODEL_NAMES:
            raise ConfigError(f"{CAMERA_KEY}.model: expected one of {', '.join(CAMERA_MODEL_NAMES)}, "
                              f"got {self.camera.model!r}")
        if not self.stereo_baseline_m > 0:
            raise ConfigError(f"sensors.stereo_baseline_m must be > 0, got {self.stereo_baseline_m}")
        # Resolving the models validates the overrides (unknown for the model, out of range).
        resolve_depth_params(self)
        resolve_imu_params(self)
        resolve_camera_params(self)

    @property
    def writes_stereo(self) -> bool:
        """Right images and T_left_right are written (asked for, or needed by the stereo depth)."""
        return self.stereo or self.depth == "zed"

    def to_table(self) -> dict:
        """The TOML/JSON form, overrides that are not set left out (so it reads back equal); no
        "camera" for the ideal camera, so that such sequences stay as they were before it existed."""
        table = {"depth": self.depth, "stereo": self.stereo, "stereo_baseline_m": self.stereo_baseline_m,
                 "imu": self.imu, "depth_params": self.depth_params.given(), "imu_params": self.imu_params.given()}
        if not self.camera.is_default:
            table["camera"] = {"model": self.camera.model, **self.camera.given()}
        return table
