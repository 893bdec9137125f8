"""What the recording-run tests check of a run's objects against the generated truth."""

import json

import numpy as np


def nearest_fused_objects(out, generated_dir) -> list[tuple[float, str, str]]:
    """Per generated object (generated_dir/objects.json): (distance (m) from its true centre to the
    nearest fused object of OUT/objects.json, in the world frame through metrics.json's
    T_align_world; that object's category; the true category)."""
    T_align = np.array(json.loads((out / "metrics.json").read_text())["T_align_world"])
    objects = json.loads((out / "objects.json").read_text())
    truth = json.loads((generated_dir / "objects.json").read_text())
    nearest = []
    for gt in truth:
        centre = np.array(gt["T_world_obj"])[:3, 3]
        nearest.append(min((float(np.linalg.norm((T_align @ np.array(o["T_world_obj"]))[:3, 3] - centre)),
                            o["category"], gt["category"]) for o in objects))
    return nearest
