"""Drop a scene's objects onto the table with MuJoCo and let them come to rest.

Each :class:`~scenes.scene.SceneObject` becomes one free body whose frame is the object's
canonical (NOCS) frame, with one convex mesh geom per ``asset.collision_parts`` (canonical
vertices times ``scale_m``, so metres in the body frame); the settled body pose is therefore the
settled ``T_world_obj``. Each distractor becomes one free body in its mesh frame, colliding by its
convex hull. The table is a static box whose top face is z = 0. World frame z up, gravity
(0, 0, -9.81) m/s^2 (../shared/CONTRACT.md).

MuJoCo re-centres every mesh asset at its own centroid and principal axes, but it moves the geom
frame by the same offset, so the mesh stays where it was given in the body frame; the body frame
is not moved because ``compiler.alignfree`` stays False (tested in tests/sim/test_physics.py).
"""

from __future__ import annotations

import hashlib
import logging
import math
import numbers
import time
from collections import OrderedDict
from dataclasses import dataclass, fields

import mujoco
import numpy as np
import trimesh

from mvrope.errors import ConfigError
from mvrope.geometry.transforms import make_transform, quaternion_xyzw_from_matrix, transform_points
from scenes.scene import Scene

log = logging.getLogger(__name__)

GRAVITY_M_S2 = (0.0, 0.0, -9.81)
"""World gravity (../shared/CONTRACT.md)."""

CONTACT_SOLREF = (0.005, 1.0)
"""Contact (time constant s, damping ratio): stiffer than MuJoCo's 0.02 s default so objects of a
few hundred grams sink well under 1 mm (measured ~0.01 mm, against ~0.2 mm with the default);
with a timestep over 2.5 ms MuJoCo raises it to 2 timesteps for stability (its refsafe rule)."""

CONTACT_SOLIMP = (0.95, 0.99, 0.001, 0.5, 2.0)
"""Contact impedance (dmin, dmax, width m, midpoint, power): near-hard once 1 mm deep."""

CONTACT_CONDIM = 6
"""Contact dimensionality: normal, 2 sliding, 1 torsional and 2 rolling friction directions."""

SOLVER_ITERATIONS = 50
"""Newton solver iterations per step (MuJoCo's default 100 is more than settling needs)."""


def _check_positive_number(name: str, value, allow_zero: bool = False) -> None:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise ConfigError(f"SettleConfig.{name}: expected a finite number, got {value!r}")
    if value < 0 or (value == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ConfigError(f"SettleConfig.{name}: must be {bound}, got {value!r}")


_MAY_BE_ZERO = ("drop_height_m", "rest_hold_s", "torsional_friction_m", "rolling_friction_m")


@dataclass(frozen=True)
class SettleConfig:
    """How to drop and settle a scene.

    timestep_s : physics step (s), at most 0.01
    max_time_s : simulated time (s) after which settling stops even if bodies still move
    drop_height_m : height (m) of each body's lowest collision vertex above z = 0 at release
    friction : sliding friction coefficient of every geom (table and bodies)
    torsional_friction_m, rolling_friction_m : MuJoCo's torsional and rolling friction
        coefficients (m: resisting torque per unit normal force); rolling resistance lets a can
        lying on its side stop instead of rolling on for seconds
    linear_speed_tol : a body is at rest below this speed of its frame origin (m/s) ...
    angular_speed_tol : ... and below this angular speed (rad/s)
    rest_hold_s : every body must stay at rest this long (s) for the scene to count as settled
    density_kg_m3 : uniform density of every body (kg/m^3); MuJoCo computes mass and inertia
        from the convex mesh geoms with it
    """

    timestep_s: float = 0.002
    max_time_s: float = 3.0
    drop_height_m: float = 0.01
    friction: float = 0.8
    torsional_friction_m: float = 0.005
    rolling_friction_m: float = 0.001
    linear_speed_tol: float = 0.005
    angular_speed_tol: float = 0.05
    rest_hold_s: float = 0.1
    density_kg_m3: float = 500.0

    def __post_init__(self):
        for f in fields(self):
            _check_positive_number(f.name, getattr(self, f.name),
                                   allow_zero=f.name in _MAY_BE_ZERO)
        if self.timestep_s > 0.01:
            raise ConfigError(f"SettleConfig.timestep_s: must be <= 0.01 s, got {self.timestep_s!r}")
        if self.rest_hold_s >= self.max_time_s:
            raise ConfigError(f"SettleConfig.rest_hold_s: must be < max_time_s ({self.max_time_s}), "
                              f"got {self.rest_hold_s!r}")


@dataclass(frozen=True)
class SettleResult:
    """The settled scene.

    T_world_obj : inst_id -> (4, 4) float64 settled rigid pose of the object's canonical frame
    T_world_distractor : (4, 4) float64 settled poses of ``scene.distractors``, in order
    sim_time_s : simulated time (s) until rest (or max_time_s)
    wall_time_s : wall-clock time (s) of the simulation loop, model compilation included
    settled : True when every body came to rest before max_time_s
    max_penetration_m : deepest contact (m, >= 0) in the settled state
    """

    T_world_obj: dict[int, np.ndarray]
    T_world_distractor: tuple[np.ndarray, ...]
    sim_time_s: float
    wall_time_s: float
    settled: bool
    max_penetration_m: float


HULL_CACHE_SIZE = 4096
"""Convex hulls kept by :func:`_hull` (a few hundred vertices each)."""
_hull_cache: OrderedDict[bytes, trimesh.Trimesh] = OrderedDict()


def _hull(vertices: np.ndarray) -> trimesh.Trimesh:
    """Convex hull of (N, 3) points; MuJoCo collides meshes by their hull anyway.

    Memoised on the points' bytes (the same hull object for the same points, which callers only
    read): scenes that reuse models at the same size, as training sets do, skip qhull and trimesh's
    repairs (~3 ms a part)."""
    points = np.ascontiguousarray(vertices, dtype=np.float64)
    key = hashlib.blake2b(points.tobytes(), digest_size=20).digest() + repr(points.shape).encode()
    hull = _hull_cache.get(key)
    if hull is None:
        hull = trimesh.convex.convex_hull(points)
        _hull_cache[key] = hull
        if len(_hull_cache) > HULL_CACHE_SIZE:
            _hull_cache.popitem(last=False)
    else:
        _hull_cache.move_to_end(key)
    return hull


def _dropped_pose(T_world_body: np.ndarray, hull_vertices_body: np.ndarray, drop_height_m: float) -> np.ndarray:
    """T_world_body shifted along z so its lowest vertex is ``drop_height_m`` above z = 0."""
    z_min = transform_points(T_world_body, hull_vertices_body)[:, 2].min()
    T = np.array(T_world_body, dtype=np.float64)
    T[2, 3] += drop_height_m - z_min
    return T


def _body_specs(scene: Scene, config: SettleConfig):
    """(name, T_world_body at release, [hull meshes in the body frame, metres]) per free body."""
    bodies = []
    for obj in scene.objects:
        parts = [_hull(obj.scale_m * np.asarray(p.vertices)) for p in obj.asset.collision_parts]
        all_v = np.concatenate([p.vertices for p in parts])
        bodies.append((f"obj{obj.inst_id}", _dropped_pose(obj.T_world_obj, all_v, config.drop_height_m), parts))
    for i, dis in enumerate(scene.distractors):
        hull = _hull(dis.mesh.vertices)
        bodies.append((f"distractor{i}", _dropped_pose(dis.T_world_mesh, hull.vertices, config.drop_height_m),
                       [hull]))
    return bodies


def _make_spec(scene: Scene, config: SettleConfig) -> mujoco.MjSpec:
    spec = mujoco.MjSpec()
    spec.modelname = "settle"
    spec.compiler.alignfree = False  # keep each free body's frame = the canonical frame
    spec.option.timestep = config.timestep_s
    spec.option.gravity = GRAVITY_M_S2
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.iterations = SOLVER_ITERATIONS
    # MuJoCo 4 finds several contact points per convex pair (multiccd is on unless disabled), so
    # a flat face rests on a face instead of rocking on one point; keep it on

    friction = [config.friction, config.torsional_friction_m, config.rolling_friction_m]
    sx, sy = scene.table.size_xy_m
    th = scene.table.thickness_m
    table = spec.worldbody.add_geom()
    table.name = "table"
    table.type = mujoco.mjtGeom.mjGEOM_BOX
    table.size = [sx / 2.0, sy / 2.0, th / 2.0]
    table.pos = [0.0, 0.0, -th / 2.0]
    table.friction = friction
    table.condim = CONTACT_CONDIM
    table.solref = CONTACT_SOLREF
    table.solimp = CONTACT_SOLIMP

    for name, T_world_body, parts in _body_specs(scene, config):
        q_xyzw = quaternion_xyzw_from_matrix(T_world_body[:3, :3])
        body = spec.worldbody.add_body()
        body.name = name
        body.pos = T_world_body[:3, 3]
        body.quat = [q_xyzw[3], q_xyzw[0], q_xyzw[1], q_xyzw[2]]  # MuJoCo is (w, x, y, z)
        body.add_freejoint()
        for k, part in enumerate(parts):
            mesh = spec.add_mesh()
            mesh.name = f"{name}_part{k}"
            mesh.uservert = np.asarray(part.vertices, dtype=np.float64).ravel()
            mesh.userface = np.asarray(part.faces, dtype=np.int32).ravel()
            mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_EXACT  # solid closed hull
            geom = body.add_geom()
            geom.name = f"{name}_part{k}"
            geom.type = mujoco.mjtGeom.mjGEOM_MESH
            geom.meshname = mesh.name
            geom.density = config.density_kg_m3
            geom.friction = friction
            geom.condim = CONTACT_CONDIM
            geom.solref = CONTACT_SOLREF
            geom.solimp = CONTACT_SOLIMP
    return spec


def build_mjcf(scene: Scene, config: SettleConfig = SettleConfig()) -> str:
    """The MJCF XML of the settling model (vertex data inline), for debugging."""
    spec = _make_spec(scene, config)
    spec.compile()
    return spec.to_xml()


def _body_pose(data: mujoco.MjData, body_id: int) -> np.ndarray:
    return make_transform(data.xmat[body_id].reshape(3, 3), data.xpos[body_id])


def settle(scene: Scene, config: SettleConfig = SettleConfig()) -> SettleResult:
    """Drop every object and distractor from ``drop_height_m`` and simulate until all rest.

    At rest = every body's origin speed < linear_speed_tol and angular speed < angular_speed_tol
    for rest_hold_s in a row. Deterministic: MuJoCo steps single-threaded.
    """
    wall_start = time.perf_counter()
    model = _make_spec(scene, config).compile()
    data = mujoco.MjData(model)
    n_bodies = len(scene.objects) + len(scene.distractors)
    hold_steps = int(math.ceil(config.rest_hold_s / config.timestep_s))
    max_steps = int(math.ceil(config.max_time_s / config.timestep_s))

    calm_steps = 0
    settled = n_bodies == 0
    steps = 0
    while not settled and steps < max_steps:
        mujoco.mj_step(model, data)
        steps += 1
        # free-joint velocity per body: world linear velocity of the origin, body angular velocity
        qvel = data.qvel.reshape(n_bodies, 6)
        calm = (np.all(np.linalg.norm(qvel[:, :3], axis=1) < config.linear_speed_tol)
                and np.all(np.linalg.norm(qvel[:, 3:], axis=1) < config.angular_speed_tol))
        calm_steps = calm_steps + 1 if calm else 0
        settled = calm_steps >= hold_steps
    mujoco.mj_forward(model, data)  # kinematics and contacts of the final state
    wall_time_s = time.perf_counter() - wall_start

    dist = data.contact.dist[: data.ncon]
    max_penetration_m = float(max(0.0, -dist.min())) if dist.size else 0.0
    T_world_obj = {obj.inst_id: _body_pose(data, model.body(f"obj{obj.inst_id}").id) for obj in scene.objects}
    T_world_distractor = tuple(_body_pose(data, model.body(f"distractor{i}").id)
                               for i in range(len(scene.distractors)))
    if not settled:
        log.warning("settle: bodies still moving after %.2f s of simulated time", data.time)
    log.debug("settle: %d bodies, %.3f s simulated, %.3f s wall, max penetration %.2e m",
              n_bodies, data.time, wall_time_s, max_penetration_m)
    return SettleResult(T_world_obj=T_world_obj, T_world_distractor=T_world_distractor,
                        sim_time_s=float(data.time), wall_time_s=wall_time_s, settled=settled,
                        max_penetration_m=max_penetration_m)
