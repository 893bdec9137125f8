"""The small test scene's TOML: 160 x 120 images with fx != fy and an off-centre principal point
(a transposed or swapped intrinsic shows), so that the generator makes a frame in a fraction of a
second. Test modules import it (pytest puts tests/ on the path through tests/conftest.py)."""

CAMERA_160X120 = """[camera]
width = 160
height = 120
fx = 140.0
fy = 138.0
cx = 81.5
cy = 58.25
"""


def tiny_scene_toml(seed: int, frames: int, count: tuple[int, int] = (3, 4), extra: str = "") -> str:
    """The scene TOML: ``count`` objects (range), the 160 x 120 camera, then ``extra`` tables."""
    return f"seed = {seed}\nframes = {frames}\n[objects]\ncount = [{count[0]}, {count[1]}]\n{CAMERA_160X120}{extra}"
