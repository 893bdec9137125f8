"""Is rendering bit-reproducible inside one process? (issue 2: same seed, same bytes)

Settles the small preset twice, renders its trajectory with several SceneRenderer instances in a
row, and prints every frame whose colour, depth or instance ids differ from the first renderer's.
Two `mvrope generate` processes with one seed write identical files. Inside one process, further
renderers used to differ from the first by a grey level on a few table pixels (frame 10 of this
scene, about half the instances): pyrender summed the lights in a set's address-dependent order,
now fixed (sim.render.pyrender_compat binds them in a fixed order). Expected output: 0 differing.

    PYTHONPATH=. python benchmarks/check_render_determinism.py [--renderers 5] [--frames 40]
"""

from __future__ import annotations

import argparse
import tomllib

import numpy as np

from sim.config import PRESET_DIR, scene_config_from_dict
from sim.generator import prepare_scene
from sim.render.scene_renderer import SceneRenderer


def render_all(config, settled):
    """[(colour, depth, ids)] per frame from a new SceneRenderer, set up as the generator does."""
    out = []
    with SceneRenderer(settled.scene, settled.physics.T_world_obj, settled.physics.T_world_distractor,
                       settled.intrinsics, blur_sigma_px=config.render.blur_sigma_px,
                       znear_m=config.render.znear_m, zfar_m=config.render.zfar_m,
                       floor_rng=np.random.default_rng(np.random.SeedSequence(config.seed, spawn_key=(0x666C,)))) as r:
        for T_world_cam in settled.T_world_cam:
            frame = r.render(T_world_cam)
            out.append((frame.color_rgb.copy(), frame.depth_m.copy(), frame.inst_ids.copy()))
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--renderers", type=int, default=5)
    p.add_argument("--frames", type=int, default=40)
    args = p.parse_args()
    d = tomllib.loads((PRESET_DIR / "small.toml").read_text())
    d["frames"], d["seed"] = args.frames, 0
    d["camera"].update(width=320, height=240, trajectory="handheld")
    for key in ("radius_m", "height_m", "sweep_deg"):
        d["camera"].pop(key)
    config = scene_config_from_dict(d)
    settled = prepare_scene(config)
    reference = render_all(config, settled)
    n_diff = 0
    for instance in range(2, args.renderers + 1):
        for i, (a, b) in enumerate(zip(reference, render_all(config, settled))):
            for name, x, y in zip(("colour", "depth", "ids"), a, b):
                if not np.array_equal(x, y):
                    where = np.argwhere(np.any(x != y, axis=-1) if x.ndim == 3 else x != y)
                    n_diff += 1
                    print(f"renderer {instance}, frame {i}, {name}: {len(where)} pixels differ, "
                          f"e.g. (row, col) {where[:3].tolist()}, instance id there {a[2][tuple(where[0])]}")
    print(f"{n_diff} differing frame outputs over {args.renderers - 1} renderers after the first")


if __name__ == "__main__":
    main()
