"""The robot's collision geometry as points, posed over a clip, against the terrain.

Geoms: robot.collision.collision_geom_ids (the MuJoCo collision geoms). Each geom becomes points
in its body's frame, each with a radius r (the point stands for the ball B(p, r)); the signed
distance of a point to the terrain is sdf(p) - r and a geom's distance is the least over its
points. Two point sets:

Support points (spacing None), for flat ground. They hold the lowest point of the geom in every
orientation, so against a plane the distance is exact (float rounding only):
- sphere: its centre, r = radius;
- capsule: the two ends of its axis segment, r = radius;
- box: its 8 corners;
- mesh: the vertices of its convex hull (the lowest vertex of the mesh is one of them; MuJoCo
  also collides a mesh as its convex hull);
- cylinder: its two rims at n points each, n chosen so that the polygon is within
  CURVE_ERROR (0.1 mm) of the rim (r (1 - cos(pi / n)) <= CURVE_ERROR);
- ellipsoid: points on its surface, as many as keep the same 0.1 mm bound for its longest
  semi-axis;
- any other kind (height field, SDF geom): the 8 corners of its bounding box (approximate).

Surface samples (spacing s), for a terrain mesh: the support points plus points of the geom's
surface (of the convex hull for meshes) such that every surface point is within s of one (for
spheres and capsules: points of the centre segment within s). The terrain SDF f is 1-Lipschitz,
so the least sampled distance is at most s above the true least distance over the surface; the
SDF grid adds its interpolation error (exact where the terrain is planar over a grid cell, at
most spacing * sqrt(3) / 2 near edges and corners; scene/sdf.py).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import mujoco
import numpy as np

from ..cache import kept, model_digest
from ..robot import collision
from ..robot.collision import (
    BOX,
    CAPSULE,
    CYLINDER,
    ELLIPSOID,
    SPHERE,
    geom_solid,
    geom_to_body,
    hull_solid,
    per_geom_points,
    rigid_root,
    surface_samples,
    unit_sphere_points,
    collision_geom_ids,
)
from ..scene.terrain import Terrain

CURVE_ERROR = 1e-4


@dataclass(frozen=True)
class CollisionSurface:
    """N points on the robot's collision geoms.

    body_ids: (N,) body of each point; points: (N, 3) body-frame positions; radii: (N,) m;
    geom_ids: (N,) the geom each point belongs to; spacing: None (support points, exact on
    flat ground) or the surface-sample spacing s (m).
    """

    body_ids: np.ndarray
    points: np.ndarray
    radii: np.ndarray
    geom_ids: np.ndarray
    spacing: float | None

    @functools.cached_property
    def bodies(self) -> np.ndarray:
        """(B,) sorted ids of the bodies that have points."""
        return np.unique(self.body_ids)

    @functools.cached_property
    def body_balls(self) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
        """Per body of `bodies`: the indices of its points, and the ball (centre (B, 3) in
        the body frame, radius (B,)) that holds its points with their radii (the centre of
        their bounding box); computed once per surface."""
        indices = [np.flatnonzero(self.body_ids == body) for body in self.bodies]
        centres, reaches = [], []
        for mine in indices:
            local, radii = self.points[mine], self.radii[mine]
            centre = 0.5 * (local.min(axis=0) + local.max(axis=0))
            centres.append(centre)
            reaches.append(float(np.max(np.linalg.norm(local - centre, axis=1) + radii)))
        return indices, np.array(centres).reshape(-1, 3), np.array(reaches)


def _ring_count(radius: float) -> int:
    """Points on a circle of radius so that the inscribed polygon is within CURVE_ERROR."""
    if radius <= CURVE_ERROR:
        return 8
    return max(8, int(np.ceil(np.pi / np.arccos(1.0 - CURVE_ERROR / radius))))


def _support_points(model: mujoco.MjModel, g: int) -> tuple[np.ndarray, float]:
    """Support points (M, 3) of geom g in its geom frame, and their radius."""
    kind, size = int(model.geom_type[g]), np.asarray(model.geom_size[g], dtype=np.float64)
    if kind == SPHERE:
        return np.zeros((1, 3)), float(size[0])
    if kind == CAPSULE:
        return np.array([[0.0, 0.0, -size[1]], [0.0, 0.0, size[1]]]), float(size[0])
    if kind == BOX:
        signs = np.array(np.meshgrid([-1.0, 1.0], [-1.0, 1.0], [-1.0, 1.0])).reshape(3, -1).T
        return signs * size, 0.0
    if kind == CYLINDER:
        n = _ring_count(size[0])
        t = 2.0 * np.pi * np.arange(n) / n
        ring = np.stack([size[0] * np.cos(t), size[0] * np.sin(t), np.zeros(n)], axis=-1)
        return np.concatenate([ring - [0.0, 0.0, size[1]], ring + [0.0, 0.0, size[1]]]), 0.0
    if kind == ELLIPSOID:
        # Fibonacci points: spacing about sqrt(4 pi / n) radians; sagitta r (1 - cos(spacing / 2))
        angle = 2.0 * np.arccos(1.0 - CURVE_ERROR / max(size.max(), 2 * CURVE_ERROR))
        n = max(200, int(np.ceil(4.0 * np.pi / angle**2)))
        return unit_sphere_points(n) * size, 0.0
    return geom_solid(model, g).points, 0.0  # mesh: hull vertices; other kinds: box corners


def _surface_points(model: mujoco.MjModel, g: int, spacing: float) -> tuple[np.ndarray, float]:
    """Support points and surface samples (spacing) of geom g in its geom frame, and radius."""
    support, radius = _support_points(model, g)
    kind = int(model.geom_type[g])
    if kind == SPHERE:
        return support, radius
    if kind == CAPSULE:
        half = float(model.geom_size[g][1])
        z = np.linspace(-half, half, max(2, int(np.ceil(2 * half / spacing)) + 1))
        return np.stack([np.zeros_like(z), np.zeros_like(z), z], axis=-1), radius
    solid = hull_solid(support) if kind == ELLIPSOID else geom_solid(model, g)
    return np.concatenate([support, surface_samples(solid, spacing)]), radius


def collision_surface(model: mujoco.MjModel, spacing: float | None = None) -> CollisionSurface:
    """Points of every collision geom of model (rules in the module docstring), kept on disk
    per model and spacing (cache.kept)."""
    if spacing is not None and not spacing > 0:
        raise ValueError(f"spacing must be positive or None, got {spacing}")

    def points_of(g: int) -> tuple[np.ndarray, float]:
        local, radius = _support_points(model, g) if spacing is None else _surface_points(model, g, spacing)
        return geom_to_body(model, g, local), radius

    def derive() -> dict[str, np.ndarray]:
        body_ids, points, radii, geom_ids = per_geom_points(model, collision_geom_ids(model), points_of)
        return dict(body_ids=body_ids.astype(np.int64), points=points, radii=radii, geom_ids=geom_ids.astype(np.int64))

    arrays = kept("collision_surface", (model_digest(model), spacing), derive, sources=[__file__, collision.__file__])
    return CollisionSurface(**arrays, spacing=spacing)


def body_points(xpos: np.ndarray, xmat: np.ndarray, body: int, local: np.ndarray) -> np.ndarray:
    """World positions (T, M, 3) of body-frame points local (M, 3) of one body over poses
    xpos (T, nbody, 3), xmat (T, nbody, 3, 3)."""
    return xpos[:, body, None, :] + np.einsum("tij,mj->tmi", xmat[:, body], local)


NEAR = 0.1


def body_terrain_distance(
    surface: CollisionSurface,
    xpos: np.ndarray,
    xmat: np.ndarray,
    terrain: Terrain | None,
    near: float = NEAR,
    exact_bodies: tuple[int, ...] = (),
) -> np.ndarray:
    """(T, B) least signed distance to the terrain of each body in surface.bodies over poses
    xpos (T, nbody, 3), xmat (T, nbody, 3, 3).

    A body's points lie in a ball (centre c, radius rho) in its frame, so d(c) - rho is a lower
    bound of its distance (the terrain distance is 1-Lipschitz). Where that bound is at least
    `near` (m) the bound is returned (the body is at least that far from the terrain), else the
    least distance over the body's points; bodies in exact_bodies always get the latter.

    The bounds of all bodies and frames come from one array expression (on a terrain mesh,
    one SDF lookup); then each body's points are posed only in the frames that need them.
    """
    terrain = Terrain.flat() if terrain is None else terrain
    flat = terrain.is_flat
    bodies = surface.bodies
    indices, centres, reaches = surface.body_balls
    posed = xpos[:, bodies] + np.einsum("tbij,bj->tbi", xmat[:, bodies], centres)  # (T, B, 3)
    out = terrain.grid_distance(posed) - reaches
    exact = np.isin(bodies, exact_bodies)
    near_rows = exact[None, :] | (out < near)  # (T, B)
    for column in np.flatnonzero(near_rows.any(axis=0)):
        body = bodies[column]
        rows = np.flatnonzero(near_rows[:, column])
        local, radii = surface.points[indices[column]], surface.radii[indices[column]]
        if flat:  # only heights: z = x_z + R[2, :] . p, one (M, 3) @ (3, R) product
            lowest = (local @ xmat[rows, body, 2, :].T - radii[:, None]).min(axis=0)
            out[rows, column] = xpos[rows, body, 2] + lowest
        else:
            z = terrain.grid_distance(body_points(xpos[rows], xmat[rows], body, local))
            out[rows, column] = (z - radii).min(axis=1)
    return out


def welded_group(model: mujoco.MjModel, body_name: str) -> list[int]:
    """Ids of the bodies rigidly attached to the named body (itself included)."""
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body_name)
    if body < 0:
        raise ValueError(f"robot body {body_name!r} is not in the model")
    root = rigid_root(model, body)
    return [b for b in range(1, model.nbody) if rigid_root(model, b) == root]
