"""The viewer's default layouts (rerun blueprints), stored in every recording so that a sequence or
a run opens arranged for reading rather than in rerun's heuristic grid of one view per entity:

    sequence:  the 3D world (camera path, boxes, depth points) | colour with masks, NOCS, depth
                                                                 (tabs) over the IMU's plots
    run:       the 3D world (estimate beside ground truth)     | the keyframe's colour with masks,
                                                                 NOCS, depth (tabs) over each
                                                                 object's rotation and translation
                                                                 errors against time
    live run:  the SLAM's own frame (map and camera)           | the keyframe's colour, mask, depth
"""

from __future__ import annotations

from mvrope.viewer.recording import import_rerun

IMAGE = "world/camera/image"
"""The ground-truth camera's image entity (colour, depth, mask and NOCS below it)."""


def _world_view(rrb, origin: str, name: str):
    """The 3D view of ``origin``: everything below it but the cameras' depth, mask and NOCS images
    (the depth is there as world points already; rerun would draw it a second time as its own
    point cloud, and the masks and NOCS would cover the colour on the image plane)."""
    hidden = [f"- {origin}/camera/image/{layer}" for layer in ("depth", "mask", "nocs")]
    return rrb.Spatial3DView(origin=origin, contents=["+ $origin/**", *hidden], name=name)


def _image_tabs(rrb, origin: str, nocs: bool = True):
    """Colour with the instance masks over it, then NOCS and depth, as tabs of 2D views."""
    views = [rrb.Spatial2DView(origin=origin, contents=["$origin/rgb", "$origin/mask"], name="colour and masks")]
    if nocs:
        views.append(rrb.Spatial2DView(origin=origin, contents=["$origin/nocs"], name="NOCS"))
    views.append(rrb.Spatial2DView(origin=origin, contents=["$origin/depth"], name="depth"))
    return rrb.Tabs(*views)


def sequence_blueprint():
    """A sequence's layout: the world in 3D on the left, images over IMU plots on the right."""
    rrb = import_rerun().blueprint
    return rrb.Blueprint(
        rrb.Horizontal(
            _world_view(rrb, "world", "world (ground truth)"),
            rrb.Vertical(_image_tabs(rrb, IMAGE),
                         rrb.Horizontal(rrb.TimeSeriesView(origin="imu/gyro", name="gyroscope (rad/s)"),
                                        rrb.TimeSeriesView(origin="imu/accel", name="accelerometer (m/s^2)")),
                         row_shares=[3, 2]),
            column_shares=[3, 2]),
        collapse_panels=True)


def _run_view(rrb, name: str | None = None):
    """The run's views: the world in 3D (estimate and ground truth) on the left, the keyframe's
    images over the per-object error plots on the right."""
    return rrb.Horizontal(
        _world_view(rrb, "world", "world: estimate (magenta) and ground truth (green)"),
        rrb.Vertical(_image_tabs(rrb, IMAGE),
                     rrb.TimeSeriesView(origin="errors/rotation_deg",
                                        name="rotation error per object (deg)"),
                     rrb.TimeSeriesView(origin="errors/translation_cm",
                                        name="translation error per object (cm)"),
                     row_shares=[2, 1, 1]),
        column_shares=[3, 2], name=name)


def run_blueprint():
    """A run's layout (``mvrope view OUT``)."""
    rrb = import_rerun().blueprint
    return rrb.Blueprint(_run_view(rrb), collapse_panels=True)


def live_run_blueprint():
    """``mvrope run --view``: a tab with the SLAM's own frame as keyframes arrive, and a tab with
    the run's layout, filled once OUT/ is written."""
    rrb = import_rerun().blueprint
    live = rrb.Horizontal(_world_view(rrb, "slam", "SLAM frame (first keyframe's camera)"),
                          _image_tabs(rrb, "slam/camera/image", nocs=False), column_shares=[3, 2], name="live")
    return rrb.Blueprint(rrb.Tabs(live, _run_view(rrb, name="run against ground truth")), collapse_panels=True)
