"""Fixtures of the export tests: a few small generated sequences and their exports, made once.

Sequences: 160 x 120 (fx != fy, off-centre principal point, H != W), three or four frames, an EuRoC
IMU on each (EuRoC needs one). ``pinhole``: the ideal camera, structure-like depth, a stereo pair.
``d435``: the RealSense colour camera preset (radial-tangential lens with k3, rolling shutter,
calibration and clock errors). ``fisheye``: the same camera with an equidistant lens, no exposure or
readout (fast to render), and a stereo pair.
"""

import pytest

from mvrope.cli import main as mvrope_main
from tiny_scene import tiny_scene_toml



FISHEYE_CAMERA = """
[sensors.camera]
model = "d435"
exposure_s = 0.0
readout_s = 0.0
distortion_model = "equidistant"
distortion_coeffs = [0.04, -0.02, 0.006, -0.001]
"""

SEQUENCES = {
    "pinhole": (4, "", ["--imu", "euroc", "--stereo", "--depth-sensor", "structure"]),
    "d435": (3, "", ["--imu", "euroc", "--camera", "d435"]),
    "fisheye": (3, FISHEYE_CAMERA, ["--imu", "euroc", "--stereo"]),
}

@pytest.fixture(scope="session")
def generated(tmp_path_factory):
    """name -> path of a generated sequence (made on first use)."""
    made = {}

    def get(name):
        if name not in made:
            frames, extra_toml, flags = SEQUENCES[name]
            root = tmp_path_factory.mktemp(f"export-{name}")
            scene = root / "scene.toml"
            scene.write_text(tiny_scene_toml(23, frames) + extra_toml)
            out = root / "seq"
            assert mvrope_main(["generate", "--out", str(out), "--scene", str(scene), "--no-progress", *flags]) == 0
            made[name] = out
        return made[name]

    return get


@pytest.fixture(scope="session")
def exported(generated, tmp_path_factory):
    """(sequence name, format) -> path of its export through ``mvrope export`` (made on first use)."""
    made = {}

    def get(name, fmt):
        if (name, fmt) not in made:
            out = tmp_path_factory.mktemp(f"export-{name}-{fmt}") / f"{name}_{fmt}"
            assert mvrope_main(["export", str(generated(name)), "--format", fmt, "--out", str(out),
                                "--no-progress"]) == 0
            made[name, fmt] = out
        return made[name, fmt]

    return get

