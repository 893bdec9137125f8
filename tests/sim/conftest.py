"""Fixtures of the generator's tests."""

import pytest

from sim.config import load_scene_config

TINY_SCENE_TOML = """
seed = 31
frames = 2
[objects]
count = [2, 3]
[camera]
width = 160
height = 120
fx = 140.0
fy = 138.0
cx = 81.5
cy = 58.25
[sensors]
stereo = true
"""
"""Two frames of a 160 x 120 stereo scene (fx != fy, off-centre principal point) for the camera
effects' end-to-end tests."""


@pytest.fixture
def tiny_scene(tmp_path):
    """The SceneConfig of TINY_SCENE_TOML, read from a file as users give it."""
    path = tmp_path / "scene.toml"
    path.write_text(TINY_SCENE_TOML)
    return load_scene_config(path)
