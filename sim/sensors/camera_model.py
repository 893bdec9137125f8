"""The colour camera's photometric sensor model: electrons, shot and read noise, gain, raw ADC,
optional RGGB Bayer mosaic and demosaicing, a tone curve, 8-bit output, optional JPEG (issue 15).

Input is the renderer's 8-bit colour image. Its shader (``sim/render/shaders/lit_fast.frag``)
encodes linear light as sqrt, so ``(value / 255) ** 2`` is the linear signal, read here as the
fraction of the raw full scale: the scene is taken as correctly exposed, white at the ADC's full
scale. At analogue gain G the ADC's full scale is ``full_well_e / G`` electrons (G = 1: the ADC
saturates with the well; ISO = base ISO x G), so a higher gain means fewer electrons for the same
image brightness, hence more noise. The chain (EMVA 1288 release 4.0 linear camera model):

    mean electrons   mu_e = s * full_well_e / G                      s: linear signal in [0, 1]
    electrons        e = Poisson(mu_e) + Normal(0, read_noise_e^2)   per photosite
    raw              raw = clip(round(e * K), 0, 2^adc_bits - 1)     K = (2^adc_bits - 1) G / full_well_e DN/e-
    colour           demosaic(raw) when bayer (OpenCV, on the uint16 raw)
    tone, output     round(255 * tone(raw / (2^adc_bits - 1)))       sRGB (IEC 61966-2-1) or x^(1/gamma)
    compression      JPEG encode and decode at jpeg_quality (OpenCV / libjpeg) when jpeg

Noise of a flat patch at linear signal s, in output DN (delta method through the tone curve):
``var = (255 tone'(s))^2 (G / full_well_e)^2 (mu_e + read_noise_e^2) + raw and 8-bit rounding``.

Randomness: one generator per image (``sim.sensors.sensor_rng``); Poisson then Gaussian draws,
each over the whole image (or mosaic) in C order, so a seed gives the same image on every run.
The ``ideal`` camera is no model at all: the rendered image unchanged.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import cv2
import numpy as np

from mvrope.errors import ConfigError
from mvrope.geometry.lens_distortion import LensDistortion

CAMERA_KEY = "sensors.camera"

RENDER_GAMMA = 2.0
"""The renderer's output encoding: lit_fast.frag writes sqrt(linear colour) (gamma 2)."""

TONE_CURVES: tuple[str, ...] = ("srgb", "gamma")
DEMOSAIC_METHODS: tuple[str, ...] = ("bilinear", "ea")
"""OpenCV demosaicing of a 16-bit raw: bilinear, or edge-aware (``_EA``). VNG takes 8-bit input only,
which would quantise the linear raw far more coarsely than the sensor's ADC, so it is left out."""

# The standard RGGB layout (top-left 2x2: R G / G B) is what OpenCV calls "BayerBG": its codes name
# the pattern by the second row's second and third pixels. Checked by the flat-colour test.
_DEMOSAIC_CODES = {"bilinear": cv2.COLOR_BayerBG2RGB, "ea": cv2.COLOR_BayerBG2RGB_EA}


@dataclass(frozen=True)
class CameraModelParams:
    """Photometric parameters of a colour camera (EMVA 1288 terms).

    full_well_e : saturation capacity of a photosite (electrons), > 0
    read_noise_e : temporal dark noise, input-referred at the set gain (electrons rms), >= 0
    gain : analogue gain (dimensionless, > 0); 1 = the ADC's full scale equals the full well
    adc_bits : raw bit depth of the ADC (8..16)
    bayer : sample an RGGB colour filter mosaic, one channel per photosite, then demosaic
    demosaic : "bilinear" | "ea" (OpenCV edge-aware), used when bayer
    tone_curve : "srgb" (IEC 61966-2-1) | "gamma" (output = linear^(1/gamma))
    gamma : exponent of the "gamma" tone curve (> 0; 1 = linear output)
    jpeg : JPEG-compress the 8-bit output (a stand-in for a lossy video codec)
    jpeg_quality : libjpeg quality, 1..100, used when jpeg
    exposure_s : time the shutter is open (s, >= 0); > 0 blurs the image with the camera's motion
        over [t - T/2, t + T/2] (:mod:`sim.sensors.motion_blur`; the frame's pose is the middle one)
    blur_step_px : largest image motion between the sub-frame renders of a blurred frame (px, > 0)
    readout_s : rolling shutter: time from the first row's exposure to the last one's (s, >= 0;
        0 = global shutter); rows are exposed line_delay_s = readout_s / (H - 1) apart
        (:mod:`sim.sensors.rolling_shutter`; the frame's pose is the first row's)
    focal_error_rel, cx_error_px, cy_error_px : calibration error: the reported fx and fy are the
        true ones times (1 + focal_error_rel) (> -0.5), the principal point is shifted by these
        pixels (:mod:`sim.sensors.calibration_error`)
    time_offset_s, timestamp_jitter_s : the camera's clock: reported frame times are the true ones
        (the IMU's clock) plus this offset (s) plus Gaussian jitter of this std (s, >= 0, at most a
        tenth of the frame period) (:mod:`sim.sensors.camera_clock`)
    vignetting : strength of the cos^4 falloff toward the corners (0 none .. 1 the natural law)
    auto_exposure : scale each frame's signal by a gain that follows scene brightness with a lag
    ae_target : auto-exposure's target mean linear signal (0 < target < 1)
    ae_time_constant_s : auto-exposure's lag (s, > 0) (:mod:`sim.sensors.exposure_control`)
    distortion_model : the lens: "none" (pinhole), "radtan" (OpenCV k1 k2 p1 p2 [k3]) or "equidistant"
        (OpenCV fisheye k1 k2 k3 k4) (:mod:`mvrope.geometry.lens_distortion`, :mod:`sim.render.lens_warp`)
    distortion_coeffs : the model's coefficients; the same lens on both images of a stereo pair
    """

    full_well_e: float = 10000.0
    read_noise_e: float = 0.0
    gain: float = 1.0
    adc_bits: int = 12
    bayer: bool = False
    demosaic: str = "bilinear"
    tone_curve: str = "srgb"
    gamma: float = 2.2
    jpeg: bool = False
    jpeg_quality: int = 95
    exposure_s: float = 0.0
    blur_step_px: float = 1.0
    readout_s: float = 0.0
    focal_error_rel: float = 0.0
    cx_error_px: float = 0.0
    cy_error_px: float = 0.0
    time_offset_s: float = 0.0
    timestamp_jitter_s: float = 0.0
    vignetting: float = 0.0
    auto_exposure: bool = False
    ae_target: float = 0.18
    ae_time_constant_s: float = 0.25
    distortion_model: str = "none"
    distortion_coeffs: tuple[float, ...] = ()

    def __post_init__(self):
        def fail(key, problem):
            raise ConfigError(f"{CAMERA_KEY}.{key} must be {problem}, got {getattr(self, key)!r}")

        for key in ("full_well_e", "read_noise_e", "gain", "gamma", "exposure_s", "blur_step_px", "readout_s",
                    "focal_error_rel", "cx_error_px", "cy_error_px", "time_offset_s", "timestamp_jitter_s",
                    "vignetting", "ae_target", "ae_time_constant_s"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                fail(key, "a finite number")
        if not self.full_well_e > 0:
            fail("full_well_e", "> 0 electrons")
        if not self.read_noise_e >= 0:
            fail("read_noise_e", ">= 0 electrons")
        if not self.gain > 0:
            fail("gain", "> 0")
        if not self.gamma > 0:
            fail("gamma", "> 0")
        if not self.exposure_s >= 0:
            fail("exposure_s", ">= 0 seconds")
        if not self.blur_step_px > 0:
            fail("blur_step_px", "> 0 pixels")
        if not self.readout_s >= 0:
            fail("readout_s", ">= 0 seconds")
        if not 0 <= self.vignetting <= 1:
            fail("vignetting", "in [0, 1]")
        if not 0 < self.ae_target < 1:
            fail("ae_target", "in (0, 1)")
        if not self.ae_time_constant_s > 0:
            fail("ae_time_constant_s", "> 0 seconds")
        if not self.timestamp_jitter_s >= 0:
            fail("timestamp_jitter_s", ">= 0 seconds")
        if not self.focal_error_rel > -0.5:
            fail("focal_error_rel", "> -0.5 (a reported focal length above half the true one)")
        for key, low, high in (("adc_bits", 8, 16), ("jpeg_quality", 1, 100)):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
                fail(key, f"an integer in {low}..{high}")
        for key in ("bayer", "jpeg", "auto_exposure"):
            if not isinstance(getattr(self, key), bool):
                fail(key, "true or false")
        if self.demosaic not in DEMOSAIC_METHODS:
            fail("demosaic", f"one of {', '.join(DEMOSAIC_METHODS)}")
        if self.tone_curve not in TONE_CURVES:
            fail("tone_curve", f"one of {', '.join(TONE_CURVES)}")
        if not isinstance(self.distortion_coeffs, (tuple, list)):
            fail("distortion_coeffs", "a list of numbers")
        object.__setattr__(self, "distortion_coeffs", tuple(self.distortion_coeffs))
        if self.distortion_model == "none":
            if self.distortion_coeffs:
                fail("distortion_coeffs", "empty with distortion_model 'none'")
        else:
            try:
                self.lens
            except ValueError as exc:
                raise ConfigError(f"{CAMERA_KEY}.{exc}") from None

    @property
    def lens(self) -> LensDistortion | None:
        """The lens distortion, None for a pinhole lens."""
        if self.distortion_model == "none":
            return None
        return LensDistortion(self.distortion_model, self.distortion_coeffs)

    @property
    def raw_max_dn(self) -> int:
        """The ADC's full-scale code (DN)."""
        return (1 << self.adc_bits) - 1

    @property
    def white_level_e(self) -> float:
        """Electrons at the ADC's full scale at this gain (electrons)."""
        return self.full_well_e / self.gain


# Device presets. The sensors' own datasheets (OV2740, OV4689) are under NDA, so the noise figures are
# estimates from public figures of comparable pixels; each line says which.
CAMERA_PRESETS: dict[str, CameraModelParams] = {
    # Intel RealSense D435 colour camera: OmniVision OV2740, 1.4 um pixels, 10-bit RAW, f/2.0, rolling
    # shutter (Intel D400-series datasheet, colour sensor table).
    "d435": CameraModelParams(
        full_well_e=4300.0,    # estimate: OmniVision's 1.4 um OV5647 pixel, 4.3 ke- (OV5647 product brief)
        read_noise_e=2.5,      # estimate: small-pixel BSI CMOS at moderate gain, 2-3 e- rms
        gain=4.0,              # estimate: 12 dB for indoor tabletop light (~300 lx) at 33 ms and f/2.0
        adc_bits=10,           # datasheet: 10-bit RAW RGB
        bayer=True,            # a Bayer colour sensor, demosaiced by the D4 vision processor's ISP
        demosaic="ea",         # estimate: the ISP's algorithm is not published; edge-aware, not bilinear
        tone_curve="srgb",     # estimate: the ISP's tone map is not published; sRGB-encoded video
        jpeg=False,            # streamed uncompressed (YUY2 / RGB8) over USB 3
        exposure_s=0.033,      # estimate: the gain above assumes the full 30 fps frame time indoors
        readout_s=0.025,       # estimate: a rolling shutter (datasheet) read in most of the 33 ms frame
        focal_error_rel=0.003, cx_error_px=1.0, cy_error_px=-0.8,  # estimate: factory calibration residuals
        time_offset_s=0.002, timestamp_jitter_s=0.0005,  # estimate: USB frame stamps against a separate IMU
        vignetting=0.5, auto_exposure=True, ae_time_constant_s=0.3,  # estimate: a wide small lens; the ISP's AE
        # estimate: librealsense reports the colour stream's model as (inverse) Brown-Conrady; a 69 deg
        # lens of this size has a few per cent of radial distortion at the corners (0.6 % here at 34 deg)
        distortion_model="radtan", distortion_coeffs=(0.10, -0.20, 0.0005, -0.0004, 0.10)),
    # Stereolabs ZED 2: two OmniVision OV4689, 2 um pixels (Stereolabs support, "readout time of the
    # ZED 2"), f/1.8 (ZED 2 datasheet); both images of the pair get these numbers.
    "zed2": CameraModelParams(
        full_well_e=8800.0,    # estimate: the 1.4 um pixel's 4.3 ke- scaled by pixel area (2 / 1.4)^2
        read_noise_e=2.5,      # estimate: as for the D435's sensor, same process generation
        gain=3.2,              # estimate: the D435's 4.0 times (1.8 / 2.0)^2 for the faster lens
        adc_bits=10,           # OV4689 product brief: 10-bit RAW output
        bayer=True,
        demosaic="ea",         # estimate, as for the D435
        tone_curve="srgb",     # estimate
        jpeg=False,            # side-by-side uncompressed video over USB 3 (ZED 2 datasheet)
        exposure_s=0.033,      # estimate: as for the D435, the same light and frame rate
        readout_s=0.025,       # estimate: rolling shutter, as for the D435
        focal_error_rel=0.003, cx_error_px=-0.9, cy_error_px=0.7,  # estimate: factory calibration residuals
        time_offset_s=0.002, timestamp_jitter_s=0.0003,  # estimate: the built-in IMU, stamped by the host
        vignetting=0.5, auto_exposure=True, ae_time_constant_s=0.3,  # estimate: as for the D435
        # estimate: the order of a ZED 2 factory calibration file's left camera (k1 k2 p1 p2 k3); the
        # SDK rectifies with these, the raw images carry them
        distortion_model="radtan", distortion_coeffs=(-0.040, 0.009, -0.0002, 0.0001, -0.005)),
    # A smartphone's main camera recording video: 1.4 um class stacked BSI sensor (e.g. Sony IMX363),
    # small lens, short exposures and a lossy codec.
    "phone": CameraModelParams(
        full_well_e=4500.0,    # estimate: 1.4 um pixel, as above with a newer process
        read_noise_e=1.8,      # estimate: stacked BSI sensors reach 1.5-2 e- rms
        gain=8.0,              # estimate: indoor video at ISO 400-800 against a base ISO of 50-100
        adc_bits=10,           # estimate: 10-bit readout at video rates
        bayer=True,
        demosaic="ea",         # estimate
        tone_curve="srgb",     # sRGB / BT.709 output
        jpeg=True,
        jpeg_quality=85,       # estimate: a stand-in for H.264/HEVC at ~15 Mbit/s, 1080p30
        exposure_s=0.0167,     # estimate: phones expose indoor video at 1/60 s and raise the ISO
        readout_s=0.02,        # estimate: phone sensors read a 1080p frame in 15-30 ms
        focal_error_rel=0.01, cx_error_px=2.5, cy_error_px=-2.0,  # estimate: a generic lens profile, no per-unit calibration
        time_offset_s=0.015, timestamp_jitter_s=0.002,  # estimate: phone camera-IMU offsets of 10-30 ms are usual
        vignetting=0.6, auto_exposure=True, ae_time_constant_s=0.15,  # estimate: tiny lens, fast AE
        # estimate: phones correct most of their lens in the ISP; what video keeps is a small residual
        distortion_model="radtan", distortion_coeffs=(0.020, -0.030, 0.0, 0.0, 0.0)),
}

CAMERA_SOURCES: dict[str, str] = {
    "ideal": "rendered colour image, no sensor model",
    "d435": "Intel RealSense D400 datasheet (OV2740, 1.4 um, 10-bit RAW, f/2.0); noise figures estimated "
            "from OmniVision's 1.4 um OV5647 (4.3 ke- full well)",
    "zed2": "Stereolabs (2x OV4689, 2 um, f/1.8); full well scaled from 1.4 um by pixel area, noise estimated",
    "phone": "1.4 um stacked BSI smartphone sensor (Sony IMX363 class); all numbers estimated, JPEG as "
             "a stand-in for the video codec",
}

CAMERA_MODEL_NAMES: tuple[str, ...] = ("ideal", *CAMERA_PRESETS)


# ----------------------------------------------------------------------------- the chain's steps


_RENDER_LINEAR = (np.arange(256, dtype=np.float64) / 255.0) ** RENDER_GAMMA
"""Linear signal of each 8-bit rendered value."""


def linear_from_render(color_rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 rendered image -> (H, W, 3) float64 linear signal in [0, 1] (1 = raw full scale)."""
    return _RENDER_LINEAR[np.asarray(color_rgb, dtype=np.uint8)]


def mosaic_rggb(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) image -> (H, W) RGGB mosaic: R at (even row, even col), B at (odd, odd), G elsewhere."""
    out = image[..., 1].copy()
    out[0::2, 0::2] = image[0::2, 0::2, 0]
    out[1::2, 1::2] = image[1::2, 1::2, 2]
    return out


def expose(signal: np.ndarray, params: CameraModelParams, rng: np.random.Generator) -> np.ndarray:
    """Linear signal (any shape, [0, 1]) -> collected electrons (float64, same shape): Poisson shot
    noise on the mean ``signal * white_level_e``, then Gaussian read noise (electrons rms)."""
    mean_e = np.clip(signal, 0.0, 1.0) * params.white_level_e
    electrons = rng.poisson(mean_e).astype(np.float64)
    if params.read_noise_e > 0:
        electrons += rng.normal(0.0, params.read_noise_e, size=electrons.shape)
    return electrons


def digitise(electrons: np.ndarray, params: CameraModelParams) -> np.ndarray:
    """Electrons -> uint16 raw DN: times the conversion gain, rounded, clipped to [0, 2^adc_bits - 1]
    (the clip at the top is the saturation of the ADC, at ``white_level_e``)."""
    raw = np.rint(electrons * (params.raw_max_dn / params.white_level_e))
    return np.clip(raw, 0, params.raw_max_dn).astype(np.uint16)


def demosaic_rggb(raw: np.ndarray, method: str) -> np.ndarray:
    """(H, W) uint16 RGGB mosaic -> (H, W, 3) uint16 RGB, same DN scale (OpenCV demosaicing)."""
    return cv2.cvtColor(raw, _DEMOSAIC_CODES[method])


def tone_curve(x: np.ndarray, params: CameraModelParams) -> np.ndarray:
    """Linear [0, 1] -> encoded [0, 1]: sRGB (IEC 61966-2-1) or x^(1/gamma)."""
    x = np.clip(x, 0.0, 1.0)
    if params.tone_curve == "gamma":
        return x ** (1.0 / params.gamma)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1.0 / 2.4) - 0.055)


def quantise_8bit(encoded: np.ndarray) -> np.ndarray:
    """Encoded [0, 1] -> uint8 (0..255), rounded to nearest."""
    return np.clip(np.rint(encoded * 255.0), 0, 255).astype(np.uint8)


def output_lut(params: CameraModelParams) -> np.ndarray:
    """(2^adc_bits,) uint8: the 8-bit output of each raw code, ``quantise_8bit(tone_curve(raw / max))``
    (a table, as an ISP's tone map is: the same numbers as the formula, at a lookup's cost)."""
    return quantise_8bit(tone_curve(np.arange(params.raw_max_dn + 1) / params.raw_max_dn, params))


def jpeg_round_trip(color_rgb: np.ndarray, quality: int) -> np.ndarray:
    """(H, W, 3) uint8 RGB encoded as JPEG at ``quality`` (1..100, OpenCV defaults otherwise: 4:2:0
    chroma) and decoded again."""
    ok, data = cv2.imencode(".jpg", cv2.cvtColor(color_rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError("OpenCV could not encode a JPEG")
    return cv2.cvtColor(cv2.imdecode(data, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def apply_camera_model(color_rgb: np.ndarray, params: CameraModelParams, rng: np.random.Generator,
                       gain: float = 1.0, vignette: np.ndarray | None = None) -> np.ndarray:
    """(H, W, 3) uint8 rendered image -> (H, W, 3) uint8 image as the camera of ``params`` records it
    (module docstring for the chain). ``gain`` (auto-exposure) and ``vignette`` ((H, W) factor)
    multiply the linear signal first. Draws all its randomness from ``rng``."""
    signal = linear_from_render(color_rgb)
    if gain != 1.0:
        signal = signal * gain
    if vignette is not None:
        signal = signal * vignette[..., None]
    if params.bayer:
        signal = mosaic_rggb(signal)
    raw = digitise(expose(signal, params, rng), params)
    if params.bayer:
        raw = demosaic_rggb(raw, params.demosaic)
    out = output_lut(params)[raw]
    if params.jpeg:
        out = jpeg_round_trip(out, params.jpeg_quality)
    return out


# ----------------------------------------------------------------------------- the model a rig carries


@dataclass(frozen=True)
class CameraModel:
    """The colour camera of a sequence: a preset name and its parameters (None for ``ideal``)."""

    name: str = "ideal"
    params: CameraModelParams | None = None

    def __post_init__(self):
        if self.name not in CAMERA_MODEL_NAMES:
            raise ConfigError(f"{CAMERA_KEY}.model: expected one of {', '.join(CAMERA_MODEL_NAMES)}, got {self.name!r}")
        if (self.name == "ideal") != (self.params is None):
            raise ValueError("the ideal camera has no parameters, every other one has")

    @property
    def is_ideal(self) -> bool:
        return self.params is None

    @property
    def lens(self) -> LensDistortion | None:
        """The lens distortion (None: a pinhole lens, as the ideal camera's)."""
        return None if self.params is None else self.params.lens

    def apply(self, color_rgb: np.ndarray, rng: np.random.Generator, gain: float = 1.0,
              vignette: np.ndarray | None = None) -> np.ndarray:
        """(H, W, 3) uint8 rendered image -> the recorded one; the ideal camera returns an equal copy."""
        if self.params is None:
            return np.array(color_rgb, dtype=np.uint8, copy=True)
        return apply_camera_model(color_rgb, self.params, rng, gain, vignette)

    def describe(self) -> dict:
        """For sequence.json "sensors": model name, every parameter, and where the numbers come from."""
        out = {"model": self.name, "params": dataclasses.asdict(self.params) if self.params else {},
               "source": CAMERA_SOURCES[self.name]}
        if self.params is not None:
            out["white_level_e"] = self.params.white_level_e
        return out


IDEAL_CAMERA = CameraModel()
