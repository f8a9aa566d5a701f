"""Generated terrains for tests and benchmarks: closed solids standing on the floor z = 0
(watertight, so the floor around them is part of the terrain), each with its height field.

    stairs(rise, run, steps, width, start)  steps of rise x run along +x from x = start, then a
                                            landing of one metre
    slope(angle, length, width, start)      a ramp rising along +x, then a landing of one metre
    step(height, depth, width, start)       one box of that height
    wall(side, thickness, height, length)   a wall along x whose face is at y = side

height(mesh, xy (..., 2)) -> z (...) gives a terrain's top at xy (0 off it).
"""

from __future__ import annotations

import numpy as np
import trimesh

LANDING = 1.0
GAP = 0.001  # metres between neighbouring stair boxes


def _box(lower, upper) -> trimesh.Trimesh:
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    box = trimesh.creation.box(extents=upper - lower)
    box.apply_translation((lower + upper) / 2)
    return box


def stairs(rise: float = 0.12, run: float = 0.3, steps: int = 3, width: float = 1.2, start: float = 0.6) -> trimesh.Trimesh:
    """Stairs up along +x: step i (0-based) is a box over x in [start + i run, start + (i + 1)
    run] of height (i + 1) rise, the last one LANDING long; y in [-width / 2, width / 2].
    Neighbouring boxes are GAP apart, so the mesh is a set of disjoint closed boxes (watertight,
    a clean pseudonormal sign) rather than boxes sharing faces."""
    boxes = []
    for i in range(steps):
        x0 = start + i * run + (GAP if i else 0.0)
        x1 = start + (i + 1) * run + (LANDING if i == steps - 1 else 0.0)
        boxes.append(_box([x0, -width / 2, 0.0], [x1, width / 2, (i + 1) * rise]))
    return trimesh.util.concatenate(boxes)


def slope(angle_degrees: float = 10.0, length: float = 1.2, width: float = 1.2, start: float = 0.6) -> trimesh.Trimesh:
    """A ramp rising at angle over length along +x from x = start, then a landing."""
    top = length * np.tan(np.radians(angle_degrees))
    end = start + length + LANDING
    w = width / 2
    profile = [(start, 0.0), (start + length, top), (end, top), (end, 0.0)]
    vertices = [(x, y, z) for x, z in profile for y in (-w, w)]
    return trimesh.convex.convex_hull(np.asarray(vertices))


def step(height: float = 0.15, depth: float = 1.0, width: float = 1.2, start: float = -0.5) -> trimesh.Trimesh:
    """One box of that height over x in [start, start + depth], y in [-width / 2, width / 2]."""
    return _box([start, -width / 2, 0.0], [start + depth, width / 2, height])


def wall(side: float = -0.45, thickness: float = 1.0, height: float = 2.0, length: float = 4.0) -> trimesh.Trimesh:
    """A wall along x (x in [-length / 2, length / 2]) of that height, its face at y = side
    and its body thickness beyond it, away from y = 0 (side < 0: y in [side - thickness, side])."""
    far = side - thickness if side < 0 else side + thickness
    return _box([-length / 2, min(side, far), 0.0], [length / 2, max(side, far), height])


def height(mesh: trimesh.Trimesh, xy: np.ndarray) -> np.ndarray:
    """The terrain's top z (...,) at xy (..., 2): the highest upward-facing triangle above xy
    (barycentric test in the xy plane, O(points x faces): for small generated meshes), 0 off it."""
    xy = np.asarray(xy, float)
    flat = xy.reshape(-1, 2)
    up = np.asarray(mesh.face_normals)[:, 2] > 1e-6
    tri = np.asarray(mesh.triangles)[up]  # (F, 3, 3)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    v0, v1 = (b - a)[:, :2], (c - a)[:, :2]
    v2 = flat[:, None, :] - a[None, :, :2]  # (N, F, 2)
    det = v0[:, 0] * v1[:, 1] - v0[:, 1] * v1[:, 0]
    u = (v2[..., 0] * v1[:, 1] - v2[..., 1] * v1[:, 0]) / det
    v = (v0[:, 0] * v2[..., 1] - v0[:, 1] * v2[..., 0]) / det
    inside = (u >= -1e-9) & (v >= -1e-9) & (u + v <= 1 + 1e-9)
    z = a[:, 2] + u * (b - a)[:, 2] + v * (c - a)[:, 2]
    top = np.where(inside, z, 0.0).max(axis=1, initial=0.0)
    return top.reshape(xy.shape[:-1])
