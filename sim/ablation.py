"""Sensor ablations: one sequence per value of one sensor parameter, all with the same scene,
trajectory, seed and random streams (``mvrope ablate``).

A parameter is named ``depth.<key>`` (a parameter of the chosen depth model, e.g.
``depth.noise_scale``), ``imu.<key>`` (e.g. ``imu.accel_noise_density``), ``camera.<key>`` (a
parameter of the colour camera preset, e.g. ``camera.read_noise_e``, ``camera.distortion_coeffs``
with list values) or ``stereo.baseline_m`` (which turns the stereo pair on).
The sweep renders every frame once (``sim.generator.generate_sensor_variants``) and writes

    OUT/ablation.json                 param, values, and the folder of each value
    OUT/<param>_<value>/              one sequence folder per value

atomically: a bad value is reported before anything is written, and an interrupted sweep leaves
no OUT.
"""

from __future__ import annotations

import dataclasses
import json
import re
import tomllib
import typing
from dataclasses import dataclass
from pathlib import Path

from mvrope.errors import ConfigError
from mvrope.io.atomic import AtomicDirectory
from scenes.config_schema import convert_value
from sim.config import SceneConfig
from sim.generator import GenerationSummary, ProgressCallback, generate_sensor_variants
from sim.sensors import SensorRig
from sim.sensors.config import CameraTable, DepthParamsTable, ImuParamsTable

_TABLES = {"depth": ("depth_params", DepthParamsTable), "imu": ("imu_params", ImuParamsTable),
           "camera": ("camera", CameraTable)}
_STEREO_KEYS = {"baseline_m": "stereo_baseline_m"}


def _known_params() -> list[str]:
    names = [f"{prefix}.{f.name}" for prefix, (_, table) in _TABLES.items() for f in dataclasses.fields(table)]
    return names + [f"stereo.{k}" for k in _STEREO_KEYS]


_BARE_WORD = re.compile(r"[A-Za-z_][A-Za-z0-9_-]*")


def split_top_level(text: str) -> list[str]:
    """"1,[0.1, -0.2],'a,b'" -> ["1", "[0.1, -0.2]", "'a,b'"]: split at the commas outside
    brackets and quotes."""
    tokens, depth, quote, start = [], 0, None, 0
    for i, ch in enumerate(text):
        if quote:
            quote = None if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch == "[":
            depth += 1
        elif ch == "]":
            depth -= 1
        elif ch == "," and depth == 0:
            tokens.append(text[start:i])
            start = i + 1
    tokens.append(text[start:])
    if depth or quote:
        raise ConfigError(f"--values: unbalanced brackets or quotes in {text!r}")
    return [t.strip() for t in tokens]


def parse_value(token: str):
    """One TOML value: a number, true/false, a list such as [0.1, -0.2, 0, 0], a quoted string,
    or a bare word (``radtan``, ``d435``) taken as a string."""
    if _BARE_WORD.fullmatch(token) and token not in ("true", "false", "inf", "nan"):
        return token
    try:
        return tomllib.loads(f"v = {token}")["v"]
    except tomllib.TOMLDecodeError:
        raise ConfigError(f"--values: {token!r} is not a number, true/false, a [list] or a word") from None


def parse_values(text: str) -> list:
    """"0.5,1,2" -> [0.5, 1, 2]; "[0.1,-0.2,0,0],[0,0,0,0]" -> two lists; "none,radtan" -> two
    strings: comma-separated TOML values (commas inside brackets belong to a list)."""
    if not text.strip():
        raise ConfigError("--values: give at least one value")
    tokens = split_top_level(text)
    if not all(tokens):
        raise ConfigError(f"--values: an empty value in {text!r}")
    values = [parse_value(t) for t in tokens]
    if len(set(map(repr, values))) != len(values):
        raise ConfigError(f"--values: repeated value in {text!r}")
    return values


def with_param(config: SceneConfig, param: str, value) -> SceneConfig:
    """``config`` with sensor parameter ``param`` set to ``value`` (validated like a scene file's)."""
    prefix, _, key = param.partition(".")
    sensors = config.sensors
    try:
        if prefix in _TABLES and key:
            attr, table = _TABLES[prefix]
            if key not in {f.name for f in dataclasses.fields(table)}:
                raise KeyError(key)
            converted = convert_value(value, typing.get_type_hints(table)[key], "command line", f"--param {param}")
            sensors = dataclasses.replace(sensors, **{attr: dataclasses.replace(getattr(sensors, attr),
                                                                                **{key: converted})})
        elif prefix == "stereo" and key in _STEREO_KEYS:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ConfigError(f"expected a number, got {value!r}")
            sensors = dataclasses.replace(sensors, stereo=True, **{_STEREO_KEYS[key]: float(value)})
        else:
            raise KeyError(param)
        new = dataclasses.replace(config, sensors=sensors)
        SensorRig.from_config(new.sensors, new.camera.fps)  # e.g. an IMU slower than the camera
        return new
    except KeyError:
        raise ConfigError(f"--param {param}: not a sensor parameter (known: {', '.join(_known_params())})") from None
    except ConfigError as exc:
        raise ConfigError(f"--param {param}={value}: {exc}") from None


def _value_text(value) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, (list, tuple)):
        return "_".join(_value_text(v) for v in value)
    return repr(value) if isinstance(value, float) else str(value)


def variant_name(param: str, value) -> str:
    """Folder name of one value: ``depth.noise_scale_0.5``; a list's items joined by ``_``
    (``camera.distortion_coeffs_0.1_-0.2_0_0``)."""
    return re.sub(r"[^A-Za-z0-9._+-]", "_", f"{param}_{_value_text(value)}")


@dataclass(frozen=True)
class AblationSummary:
    out_dir: Path
    param: str
    values: tuple
    sequences: tuple[GenerationSummary, ...]

    def describe(self) -> str:
        return (f"{self.out_dir}: {len(self.values)} sequences over {self.param} = "
                f"{', '.join(map(str, self.values))}, {self.sequences[0].n_frames} frames each, "
                f"{self.sequences[0].total_s:.1f} s in all")


def run_ablation(config: SceneConfig, out_dir: str | Path, param: str, values: list, overwrite: bool = False,
                 progress: ProgressCallback | None = None) -> AblationSummary:
    """Write one sequence per value of ``param`` (same scene, trajectory and seed) under ``out_dir``."""
    configs = [with_param(config, param, v) for v in values]  # every value checked before writing
    names = [variant_name(param, v) for v in values]
    if len(set(names)) != len(names):
        raise ConfigError(f"--values: two values give the same folder name ({', '.join(names)})")
    with AtomicDirectory(out_dir, overwrite=overwrite) as folder:
        summaries = generate_sensor_variants(configs, [folder.path / n for n in names], progress=progress)
        manifest = {"param": param, "values": values, "sequences": names, "seed": config.seed,
                    "scene": config.source}
        (folder.path / "ablation.json").write_text(json.dumps(manifest, indent=2) + "\n")
        final = folder.commit()
    return AblationSummary(final, param, tuple(values),
                           tuple(dataclasses.replace(s, out_dir=final / s.out_dir.name) for s in summaries))
