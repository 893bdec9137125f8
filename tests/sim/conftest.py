"""Fixtures of the generator's tests."""

import pytest

from sim.config import load_scene_config
from tiny_scene import tiny_scene_toml

TINY_SCENE_TOML = tiny_scene_toml(31, 2, (2, 3), "[sensors]\nstereo = true\n")
"""Two frames of a 160 x 120 stereo scene (fx != fy, off-centre principal point) for the camera
effects' end-to-end tests."""


@pytest.fixture
def tiny_scene(tmp_path):
    """The SceneConfig of TINY_SCENE_TOML, read from a file as users give it."""
    path = tmp_path / "scene.toml"
    path.write_text(TINY_SCENE_TOML)
    return load_scene_config(path)
