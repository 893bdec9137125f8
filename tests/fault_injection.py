"""Faults injected into one pipeline block each, to show that the regression suite catches them.

``MVROPE_FAULT=<name> python -m pytest tests/regression`` runs the tests with that fault in place
(tests/conftest.py applies it before any test module is imported, so every reference to the
patched function sees the fault); ``benchmarks/fault_table.py`` runs the suite once per fault
and prints which tests failed. Each fault is small and plausible: the kind of bug that leaves
every output looking reasonable.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial.transform import Rotation


def registration_rotation_bias() -> None:
    """Registration returns every rotation turned by 2 deg about the camera's x axis."""
    import mvrope.objects.fusion as fusion
    import mvrope.objects.registration as registration

    original = registration.register_nocs_to_depth
    bias = Rotation.from_euler("x", 2.0, degrees=True).as_matrix()

    def biased(*args, **kwargs):
        reg = original(*args, **kwargs)
        if isinstance(reg, registration.Registration):
            reg = dataclasses.replace(reg, R=bias @ reg.R)
        return reg

    registration.register_nocs_to_depth = fusion.register_nocs_to_depth = biased


def slam_scale_error() -> None:
    """The SLAM's metric scale is 1 % too large (poses' translations and depth alike)."""
    import mvrope.slam.slam as slam

    original = slam.run_slam
    factor = 1.01

    def scaled(*args, **kwargs):
        result = original(*args, **kwargs)
        keyframes = []
        for kf in result.keyframes:
            T = kf.T_world_cam.copy()
            T[:3, 3] *= factor
            keyframes.append(dataclasses.replace(kf, T_world_cam=T, depth_m=kf.depth_m * np.float32(factor),
                                                 inv_depth_grid=kf.inv_depth_grid / factor))
        return dataclasses.replace(result, keyframes=tuple(keyframes))

    slam.run_slam = scaled


def wrong_symmetry_flag() -> None:
    """The object stage takes symmetric classes for asymmetric ones and the other way round."""
    import mvrope.objects.fusion as fusion

    original = fusion.is_y_symmetric
    fusion.is_y_symmetric = lambda class_id, handle_visible: not original(class_id, handle_visible)


def dropped_pose_graph_edges() -> None:
    """The batch pose graph silently loses every other object edge."""
    import mvrope.objects.fusion as fusion

    original = fusion.solve_pose_graph

    def dropping(problem, config):
        keep = np.arange(len(problem.object_edges)) % 2 == 0
        edges = tuple(e for e, k in zip(problem.object_edges, keep) if k)
        solution = original(dataclasses.replace(problem, object_edges=edges), config)
        inlier = np.zeros(len(keep), dtype=bool)
        inlier[keep] = solution.edge_inlier
        return dataclasses.replace(solution, edge_inlier=inlier)

    fusion.solve_pose_graph = dropping


def intrinsics_shift() -> None:
    """The pipeline sees the principal point one pixel to the right of where it is."""
    import mvrope.pipeline as pipeline

    original = pipeline.run

    def shifted(sequence, config, progress=None):
        I = sequence.intrinsics
        moved = dataclasses.replace(I, cx=I.cx + 1.0)
        return original(dataclasses.replace(sequence, intrinsics=moved), config, progress)

    pipeline.run = shifted


def swapped_nocs_channels() -> None:
    """The NOCS maps reach the object stage with their x and z channels swapped."""
    import mvrope.pipeline as pipeline

    original = pipeline.NocsStage.nocs

    def swapped(self, *args, **kwargs):
        return original(self, *args, **kwargs)[..., ::-1]

    pipeline.NocsStage.nocs = swapped


FAULTS = {
    "registration: 2 deg rotation bias": registration_rotation_bias,
    "SLAM: 1 % scale error": slam_scale_error,
    "fusion: wrong symmetry flag": wrong_symmetry_flag,
    "pose graph: dropped edges": dropped_pose_graph_edges,
    "intrinsics: 1 px principal point shift": intrinsics_shift,
    "NOCS: swapped x and z channels": swapped_nocs_channels,
}
"""Fault name -> the function that puts it in place (for the rest of the process)."""


def apply_fault(name: str) -> None:
    if name not in FAULTS:
        raise KeyError(f"MVROPE_FAULT={name!r} is not one of: {'; '.join(FAULTS)}")
    FAULTS[name]()
