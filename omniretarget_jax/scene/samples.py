"""Scene points of the interaction mesh: seeded, area-weighted samples of the terrain near the
motion.

"Near the motion" is the xy footprint: points whose horizontal distance to the nearest keypoint
is at most radius. Samples are uniform over the part of the terrain surface inside the
footprint (area-weighted face choice, uniform barycentric point, rejection outside the
footprint). Faces pointing straight down (normal z < -0.99: box bottoms on the floor, slab
undersides) are skipped by default: nothing of the robot reaches them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

from .sdf import mesh_signed_distance

if TYPE_CHECKING:
    import trimesh

_MAX_ROUNDS = 64


def _near_faces(
    mesh: trimesh.Trimesh,
    footprint: cKDTree,
    radius: float,
    skip_downward: bool,
    ground_plane: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Triangles (F', 3, 3) that may reach into the footprint, their areas (F',), and (F',)
    True for the two triangles of the ground plane z = 0 (when ground_plane) under the
    footprint's bounding box."""
    triangles = np.asarray(mesh.triangles, dtype=np.float64)
    areas = np.asarray(mesh.area_faces, dtype=np.float64)
    centroid_xy = triangles[:, :, :2].mean(axis=1)
    reach = np.linalg.norm(triangles[:, :, :2] - centroid_xy[:, None], axis=-1).max(axis=1)
    dist, _ = footprint.query(centroid_xy)
    keep = (dist <= radius + reach) & (areas > 0)
    if skip_downward:
        keep &= np.asarray(mesh.face_normals)[:, 2] >= -0.99
    triangles, areas = triangles[keep], areas[keep]
    is_ground = np.zeros(len(triangles), dtype=bool)
    if ground_plane:
        lo = footprint.data.min(axis=0) - radius
        hi = footprint.data.max(axis=0) + radius
        corners = np.array(
            [[lo[0], lo[1], 0.0], [hi[0], lo[1], 0.0], [hi[0], hi[1], 0.0], [lo[0], hi[1], 0.0]]
        )
        ground = np.stack([corners[[0, 1, 2]], corners[[0, 2, 3]]])
        half = 0.5 * (hi[0] - lo[0]) * (hi[1] - lo[1])
        triangles = np.concatenate([triangles, ground])
        areas = np.concatenate([areas, [half, half]])
        is_ground = np.concatenate([is_ground, [True, True]])
    return triangles, areas, is_ground


def _draw(
    mesh: trimesh.Trimesh,
    faces: tuple[np.ndarray, np.ndarray, np.ndarray],
    footprint: cKDTree,
    count: int,
    radius: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """(count, 3) area-weighted surface points inside the footprint, in draw order.

    faces: _near_faces' output. Ground-plane points under the mesh (inside a box standing on
    the floor: negative distance 0.1 mm above them) are rejected. When the footprint holds too
    little surface to reach count after _MAX_ROUNDS batches, the rest are the drawn points
    nearest to the footprint.
    """
    triangles, areas, is_ground = faces
    accepted, rejected, rejected_dist = [], [], []
    total = 0
    batch = max(4 * count, 1024)
    prob = areas / areas.sum()
    for _ in range(_MAX_ROUNDS):
        face = rng.choice(len(triangles), size=batch, p=prob)
        r1, r2 = rng.random(batch), rng.random(batch)
        s = np.sqrt(r1)
        bary = np.stack([1.0 - s, s * (1.0 - r2), s * r2], axis=-1)
        pts = np.einsum("nk,nkd->nd", bary, triangles[face])
        dist, _ = footprint.query(pts[:, :2])
        inside = dist <= radius
        on_ground = is_ground[face] & inside
        if on_ground.any():
            sdf, _ = mesh_signed_distance(mesh, pts[on_ground] + [0.0, 0.0, 1e-4])
            under = np.flatnonzero(on_ground)[sdf < 0]
            inside[under] = False
            dist[under] = np.inf  # never used to fill up either
        accepted.append(pts[inside])
        rejected.append(pts[~inside])
        rejected_dist.append(dist[~inside])
        total += int(inside.sum())
        if total >= count:
            break
    good = np.concatenate(accepted)[:count]
    if len(good) < count:
        far = np.concatenate(rejected)
        order = np.argsort(np.concatenate(rejected_dist), kind="stable")
        good = np.concatenate([good, far[order[: count - len(good)]]])
    return good


def terrain_samples(
    mesh: trimesh.Trimesh,
    keypoints: np.ndarray,
    count: int,
    radius: float = 0.5,
    seed: int = 0,
    skip_downward: bool = True,
    ground_plane: bool = False,
) -> np.ndarray:
    """(count, 3) seeded area-weighted samples of the terrain within radius (m, horizontal) of
    the keypoints (K, 3) or (T, K, 3). ground_plane: the plane z = 0 (outside the mesh's
    solids) is part of the terrain surface, as in Terrain(ground_plane=True).

    Raises ValueError when no terrain face comes within radius of the keypoints.
    """
    if count <= 0:
        return np.zeros((0, 3))
    kp_xy = np.asarray(keypoints, dtype=np.float64).reshape(-1, 3)[:, :2]
    footprint = cKDTree(kp_xy)
    faces = _near_faces(mesh, footprint, radius, skip_downward, ground_plane)
    if len(faces[0]) == 0:
        raise ValueError(f"no terrain face lies within {radius} m (horizontally) of the motion")
    return _draw(mesh, faces, footprint, count, radius, np.random.default_rng(seed))


def terrain_samples_per_frame(
    mesh: trimesh.Trimesh,
    keypoints: np.ndarray,
    count: int,
    radius: float = 0.5,
    seed: int = 0,
    skip_downward: bool = True,
    ground_plane: bool = False,
    max_pool: int = 50_000,
    frames: np.ndarray | None = None,
) -> np.ndarray:
    """(T', count, 3) samples following the motion, for its frames `frames` (T',) (indices;
    None: all T): per frame, count points of one seeded pool (area-weighted samples
    over the whole clip's footprint) within radius of that frame's keypoints (T, K, 3).

    A frame takes its window's pool points in pool order, so a point stays selected while it
    stays in the window and nothing earlier enters; given the pool, a frame's samples do not
    depend on which other frames are sampled. The pool is grown (at most twice, up to
    max_pool) until 90 % of the sampled frames' windows hold count points; a frame still short
    (little terrain under it) is filled with the pool points nearest to its keypoints.
    """
    kps = np.asarray(keypoints, dtype=np.float64)
    if kps.ndim != 3 or kps.shape[-1] != 3:
        raise ValueError(f"keypoints must have shape (T, K, 3), got {kps.shape}")
    frames = np.arange(len(kps)) if frames is None else np.asarray(frames)
    if frames.ndim != 1 or not np.issubdtype(frames.dtype, np.integer) or np.any((frames < 0) | (frames >= len(kps))):
        raise ValueError(f"frames must be frame indices (T',) in [0, {len(kps)}), got {frames!r}")
    sampled = kps[frames]
    num_frames = sampled.shape[0]
    if count <= 0:
        return np.zeros((num_frames, 0, 3))
    footprint = cKDTree(kps[:, :, :2].reshape(-1, 2))
    kps = sampled
    faces = _near_faces(mesh, footprint, radius, skip_downward, ground_plane)
    if len(faces[0]) == 0:
        raise ValueError(f"no terrain face lies within {radius} m (horizontally) of the motion")

    pool_size = 4 * count
    for _ in range(3):
        pool = _draw(mesh, faces, footprint, pool_size, radius, np.random.default_rng(seed))
        pool_tree = cKDTree(pool[:, :2])
        windows = [
            np.unique(np.concatenate(pool_tree.query_ball_point(kps[t, :, :2], radius))).astype(int)
            for t in range(num_frames)
        ]
        low = float(np.percentile([len(w) for w in windows], 10))
        if low >= count or pool_size >= max_pool:
            break
        pool_size = min(max_pool, int(np.ceil(pool_size * 1.25 * count / max(low, 1.0))))

    out = np.empty((num_frames, count, 3))
    for t, window in enumerate(windows):
        chosen = window[:count]
        if len(chosen) < count:
            dist, idx = pool_tree.query(kps[t, :, :2], k=min(2 * count, len(pool)))
            order = np.argsort(np.ravel(dist), kind="stable")
            near = np.ravel(idx)[order]
            _, first = np.unique(near, return_index=True)
            near = near[np.sort(first)]
            near = near[~np.isin(near, chosen)]
            chosen = np.concatenate([chosen, near[: count - len(chosen)]])
        out[t] = pool[chosen]
    return out
