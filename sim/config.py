"""The scene TOML document (../shared/CONTRACT.md): content, camera, rendering, physics and sensors.

Every key has a default, so an empty file is a valid scene. Unknown keys and wrong types are
:class:`mvrope.errors.ConfigError` naming the file and the key. Presets live in ``scenes/presets/``.
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from mvrope.errors import ConfigError, InputFileError
from scenes.config import (ClutterConfig, ExplicitObject, LightingConfig, ObjectsConfig,
                           TableConfig)
from scenes.config_schema import convert_value, dataclass_from_table, dataclass_to_table
from sim.physics import SettleConfig
from sim.sensors.config import SensorsConfig
from sim.trajectory import TrajectoryConfig

PRESET_DIR = Path(__file__).resolve().parent.parent / "scenes" / "presets"


@dataclass(frozen=True)
class CameraConfig:
    """Image size and intrinsics (hfov_deg unless fx/fy/cx/cy are all given), frame rate, and the
    trajectory (``trajectory`` = its kind; its other keys sit in the same ``[camera]`` table)."""

    width: int = 640
    height: int = 480
    hfov_deg: float = 60.0
    fx: float | None = None
    fy: float | None = None
    cx: float | None = None
    cy: float | None = None
    fps: float = 30.0
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)

    def __post_init__(self):
        if not (16 <= self.width <= 8192 and 16 <= self.height <= 8192):
            raise ConfigError(f"camera: image size must be 16..8192 px, got {self.width}x{self.height}")
        if not 1.0 <= self.hfov_deg <= 170.0:
            raise ConfigError(f"camera.hfov_deg must be in [1, 170], got {self.hfov_deg}")
        given = [v is not None for v in (self.fx, self.fy, self.cx, self.cy)]
        if any(given) and not all(given):
            raise ConfigError("camera: give all of fx, fy, cx, cy or none of them")
        if all(given) and not (self.fx > 0 and self.fy > 0):
            raise ConfigError(f"camera: fx and fy must be positive, got {self.fx}, {self.fy}")
        if not self.fps > 0:
            raise ConfigError(f"camera.fps must be positive, got {self.fps}")


GROUND_TRUTH_OUTPUTS = ("flow", "normals")
"""Optional per-frame ground truth (``[render] ground_truth``, ``mvrope generate --gt``)."""


@dataclass(frozen=True)
class RenderConfig:
    """blur_sigma_px: Gaussian lens blur of the colour image (px), which also anti-aliases it;
    handle_min_pixels: a mug's handle counts as visible when at least this many handle pixels show;
    ground_truth: optional per-frame outputs, of GROUND_TRUTH_OUTPUTS: "flow" (NNNN_flow_fwd.png to
    the next frame, NNNN_flow_bwd.png to the previous one), "normals" (NNNN_normals.png)."""

    blur_sigma_px: float = 0.6
    handle_min_pixels: int = 10
    znear_m: float = 0.02
    zfar_m: float = 20.0
    ground_truth: tuple[str, ...] = ()

    def __post_init__(self):
        if self.blur_sigma_px < 0:
            raise ConfigError(f"render.blur_sigma_px must be >= 0, got {self.blur_sigma_px}")
        if self.handle_min_pixels < 1:
            raise ConfigError(f"render.handle_min_pixels must be >= 1, got {self.handle_min_pixels}")
        if not 0 < self.znear_m < self.zfar_m:
            raise ConfigError("render: need 0 < znear_m < zfar_m")
        unknown = [g for g in self.ground_truth if g not in GROUND_TRUTH_OUTPUTS]
        if unknown or len(set(self.ground_truth)) != len(self.ground_truth):
            raise ConfigError(f"render.ground_truth: expected distinct values of {', '.join(GROUND_TRUTH_OUTPUTS)}, "
                              f"got {list(self.ground_truth)}")


@dataclass(frozen=True)
class SceneConfig:
    """A whole scene. ``source`` is the file it came from (for error messages and mesh paths)."""

    seed: int = 0
    frames: int = 120
    objects: ObjectsConfig = field(default_factory=ObjectsConfig)
    object: tuple[ExplicitObject, ...] = ()
    camera: CameraConfig = field(default_factory=CameraConfig)
    table: TableConfig = field(default_factory=TableConfig)
    lighting: LightingConfig = field(default_factory=LightingConfig)
    clutter: ClutterConfig = field(default_factory=ClutterConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    physics: SettleConfig = field(default_factory=SettleConfig)
    sensors: SensorsConfig = field(default_factory=SensorsConfig)
    source: str = "<defaults>"
    base_dir: str = "."

    def __post_init__(self):
        if self.seed < 0:
            raise ConfigError(f"seed must be >= 0, got {self.seed}")
        if not 1 <= self.frames <= 100_000:
            raise ConfigError(f"frames must be in 1..100000, got {self.frames}")
        if self.objects.count_range[1] + len(self.object) > 250:
            raise ConfigError("at most 250 objects fit in an 8-bit mask")

    @property
    def duration_s(self) -> float:
        """Length of the capture (s): the time of the last frame."""
        return max(self.frames - 1, 1) / self.camera.fps

    def replace(self, **changes) -> "SceneConfig":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        """The full resolved config, as written to sequence.json (``source``/``base_dir`` left out)."""
        d = dataclass_to_table(self)
        d.pop("source")
        d.pop("base_dir")
        camera = d["camera"]
        trajectory = camera.pop("trajectory")
        camera["trajectory"] = trajectory.pop("kind")
        trajectory.pop("duration_s")  # set from frames and fps, not a key of its own
        camera.update(trajectory)
        d["sensors"] = self.sensors.to_table()  # overrides that are not set left out
        if not self.render.ground_truth:  # sequences without the optional outputs stay byte-identical
            d["render"].pop("ground_truth")
        return d


_TOP_LEVEL = {"seed": int, "frames": int}
_SECTIONS = {"objects": ObjectsConfig, "table": TableConfig, "lighting": LightingConfig,
             "clutter": ClutterConfig, "render": RenderConfig, "physics": SettleConfig,
             "sensors": SensorsConfig}


def _camera_from_table(table: dict, source: str) -> CameraConfig:
    """[camera] mixes image keys and trajectory keys; ``trajectory`` names the trajectory kind."""
    image_keys = {f.name for f in dataclasses.fields(CameraConfig)} - {"trajectory"}
    trajectory_keys = {f.name for f in dataclasses.fields(TrajectoryConfig)} - {"kind", "duration_s"}
    image, trajectory = {}, {}
    for key, value in table.items():
        if key == "trajectory":
            trajectory["kind"] = convert_value(value, str, source, "camera.trajectory")
        elif key in image_keys:
            image[key] = value
        elif key in trajectory_keys:
            trajectory[key] = value
        else:
            known = ", ".join(sorted(image_keys | trajectory_keys | {"trajectory"}))
            raise ConfigError(f"{source}: camera.{key}: unknown key (known keys here: {known})")
    trajectory_config = dataclass_from_table(TrajectoryConfig, trajectory, source, "camera")
    camera = dataclass_from_table(CameraConfig, image, source, "camera")
    return dataclasses.replace(camera, trajectory=trajectory_config)


def scene_config_from_dict(data: dict, source: str = "<dict>", base_dir: str = ".") -> SceneConfig:
    """Validate a parsed TOML document (or the ``scene`` of a sequence.json) into a SceneConfig."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a table of scene settings, got {type(data).__name__}")
    _check_key_names(data, source)
    kwargs: dict = {}
    for key, value in data.items():
        if key in _TOP_LEVEL:
            kwargs[key] = convert_value(value, _TOP_LEVEL[key], source, key)
        elif key in _SECTIONS:
            if not isinstance(value, dict):
                raise ConfigError(f"{source}: {key}: expected a [{key}] table, got {value!r}")
            kwargs[key] = dataclass_from_table(_SECTIONS[key], value, source, key)
        elif key == "camera":
            if not isinstance(value, dict):
                raise ConfigError(f"{source}: camera: expected a [camera] table, got {value!r}")
            kwargs["camera"] = _camera_from_table(value, source)
        elif key == "object":
            if not isinstance(value, list):
                raise ConfigError(f"{source}: object: expected [[object]] tables, got {value!r}")
            kwargs["object"] = tuple(
                dataclass_from_table(ExplicitObject, v, source, f"object[{i}]") if isinstance(v, dict)
                else _not_table(source, i, v) for i, v in enumerate(value))
        else:
            known = ", ".join(sorted([*_TOP_LEVEL, *_SECTIONS, "camera", "object"]))
            raise ConfigError(f"{source}: {key}: unknown key (known top-level keys: {known})")
    try:
        return SceneConfig(source=source, base_dir=base_dir, **kwargs)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def _check_key_names(value, source: str, prefix: str = "") -> None:
    """Refuse keys no scene key can be (not printable, e.g. a quoted TOML key holding a newline)
    before they reach an error message, which must stay one line."""
    if isinstance(value, list):
        for v in value:
            _check_key_names(v, source, prefix)
    elif isinstance(value, dict):
        for key, v in value.items():
            if not isinstance(key, str) or not key.isprintable():
                raise ConfigError(f"{source}: {prefix}{key!r}: unknown key")
            _check_key_names(v, source, f"{prefix}{key}.")


def _not_table(source, i, v):
    raise ConfigError(f"{source}: object[{i}]: expected a table, got {v!r}")


def list_presets() -> list[str]:
    return sorted(p.stem for p in PRESET_DIR.glob("*.toml"))


def load_scene_config(name_or_path: str | Path) -> SceneConfig:
    """A preset name (``small``) or a TOML file path -> SceneConfig."""
    path = Path(name_or_path)
    if path.suffix != ".toml" and not path.exists():
        preset = PRESET_DIR / f"{name_or_path}.toml"
        if not preset.exists():
            raise ConfigError(f"unknown scene {str(name_or_path)!r}: not a file, and no preset of that "
                              f"name (presets: {', '.join(list_presets())})")
        path = preset
    if not path.is_file():
        raise InputFileError(path, "scene file not found")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputFileError(path, f"not valid TOML: {exc}") from None
    except ValueError as exc:  # an integer of more than 4300 digits (Python's int conversion limit)
        raise InputFileError(path, f"not valid TOML: {' '.join(str(exc).split())[:120]}") from None
    except RecursionError:
        raise InputFileError(path, "not valid TOML: nested too deeply") from None
    return scene_config_from_dict(data, source=str(path), base_dir=str(path.parent.resolve()))
