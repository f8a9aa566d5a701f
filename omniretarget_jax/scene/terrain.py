"""Terrain meshes: loading, scaling about the world origin, atomic export, and the Terrain value.

Coordinates are taken as stored in the file (metres, +Z up); no axis conversion is applied, so
a glTF exported +Y up must be rotated before use.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import jax
import numpy as np
import trimesh

from ..files import write_atomic
from .sdf import (
    SdfGrid,
    build_sdf_grid,
    flat_ground_lookup,
    mesh_signed_distance,
    region_of_interest,
    sdf_lookup,
)

TERRAIN_SUFFIXES = (".obj", ".stl", ".ply", ".gltf", ".glb")


def load_terrain(path: str | Path) -> trimesh.Trimesh:
    """Load a terrain mesh (.obj, .stl, .ply, .gltf, .glb); a scene is concatenated into one
    mesh with its node transforms applied.

    Raises FileNotFoundError for a missing file and ValueError (naming the file) for an
    unsupported suffix, an unreadable file, or a mesh without vertices or faces.
    """
    path = Path(path).expanduser()
    if not path.is_file():
        raise FileNotFoundError(f"terrain mesh file not found: {path}")
    suffix = path.suffix.lower()
    if suffix not in TERRAIN_SUFFIXES:
        raise ValueError(
            f"terrain mesh {path}: unsupported file type {suffix!r}; expected one of "
            f"{', '.join(TERRAIN_SUFFIXES)}"
        )
    try:
        loaded = trimesh.load(str(path), file_type=suffix[1:], force="mesh")
    except Exception as err:
        raise ValueError(f"terrain mesh {path} could not be read: {err}") from err
    if not isinstance(loaded, trimesh.Trimesh):
        kind = type(loaded).__name__
        raise ValueError(f"terrain mesh {path} holds no triangle mesh (got {kind})")
    if len(loaded.vertices) == 0 or len(loaded.faces) == 0:
        raise ValueError(
            f"terrain mesh {path} is empty: {len(loaded.vertices)} vertices, "
            f"{len(loaded.faces)} faces"
        )
    if not np.all(np.isfinite(loaded.vertices)):
        raise ValueError(f"terrain mesh {path} has non-finite vertex coordinates")
    return loaded


def scale_terrain(mesh: trimesh.Trimesh, factor: float) -> trimesh.Trimesh:
    """A copy of mesh with every vertex multiplied by factor (> 0): scaling about the origin."""
    if not np.isfinite(factor) or factor <= 0:
        raise ValueError(f"terrain scale factor must be a positive number, got {factor}")
    scaled = mesh.copy()
    scaled.vertices = np.asarray(mesh.vertices, dtype=np.float64) * float(factor)
    return scaled


def write_terrain(mesh: trimesh.Trimesh, path: str | Path) -> Path:
    """Write mesh to path (format from the suffix, one of TERRAIN_SUFFIXES) atomically: to a
    temporary file in the same folder, then renamed over path. Returns the path.

    A .gltf file embeds its buffers; .obj is written without materials.
    """
    path = Path(path).expanduser()
    suffix = path.suffix.lower()
    if suffix not in TERRAIN_SUFFIXES:
        raise ValueError(
            f"cannot write terrain {path}: unsupported file type {suffix!r}; expected one of "
            f"{', '.join(TERRAIN_SUFFIXES)}"
        )
    if suffix == ".gltf":
        data = mesh.export(file_type="gltf", embed_buffers=True)["model.gltf"]
    else:
        data = mesh.export(file_type=suffix[1:])
    if isinstance(data, str):
        data = data.encode("utf-8")
    write_atomic(path, lambda stream: stream.write(data))
    return path


def terrain_distance(mesh: trimesh.Trimesh | None, points: np.ndarray, ground_plane: bool) -> np.ndarray:
    """Exact signed distance (N,) of points (..., 3) above a terrain (host, libigl): mesh None
    is flat ground (z); ground_plane adds the floor z <= 0 to the mesh (min(sdf, z))."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if mesh is None:
        return points[:, 2].copy()
    distance, _ = mesh_signed_distance(mesh, points)
    return np.minimum(distance, points[:, 2]) if ground_plane else distance


SUPPORT_REACH = 0.1  # metres a surface may lie above a point and still be its support


def terrain_support(
    mesh: trimesh.Trimesh | None,
    points: np.ndarray,
    ground_plane: bool,
    reach: float = SUPPORT_REACH,
    chunk: int = 4096,
) -> np.ndarray:
    """z (N,) of the terrain surface straight below points (..., 3): the highest upward-facing
    triangle over each point's xy whose height there is at most the point's z + reach (a sole
    a little inside a box top stands on it; a box top far above, e.g. a wall's, is not its
    support), and the floor z = 0 when ground_plane (or mesh None); NaN where there is none.

    A vertical query, unlike the signed distance: a point beside or inside a wall gets the
    floor below it, not the wall's face. O(points x faces) in chunks of points.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    floor = 0.0 if ground_plane or mesh is None else -np.inf
    support = np.full(len(points), floor)
    if mesh is not None:
        up = np.asarray(mesh.face_normals)[:, 2] > 1e-3  # walls (vertical faces) hold nothing up
        triangles = np.asarray(mesh.triangles, dtype=np.float64)[up]  # (F, 3, 3)
        for start in range(0, len(points), chunk):
            part = points[start : start + chunk]
            lower, upper = part[:, :2].min(axis=0), part[:, :2].max(axis=0)
            near = (triangles[..., :2].max(axis=1) >= lower).all(axis=1) & (triangles[..., :2].min(axis=1) <= upper).all(axis=1)
            tops = _heights_over(triangles[near], part[:, :2])  # (n, F'), -inf off a triangle
            tops = np.where(tops <= part[:, 2:3] + reach, tops, -np.inf)
            support[start : start + chunk] = np.maximum(support[start : start + chunk], tops.max(axis=1, initial=-np.inf))
    return np.where(np.isfinite(support), support, np.nan)


def _heights_over(triangles: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(N, F) z of each triangle (F, 3, 3) at each xy (N, 2) (barycentric test in the xy
    plane), -inf where xy is outside it."""
    a, b, c = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    v0, v1 = (b - a)[:, :2], (c - a)[:, :2]
    v2 = xy[:, None, :] - a[None, :, :2]  # (N, F, 2)
    det = v0[:, 0] * v1[:, 1] - v0[:, 1] * v1[:, 0]
    u = (v2[..., 0] * v1[:, 1] - v2[..., 1] * v1[:, 0]) / det
    v = (v0[:, 0] * v2[..., 1] - v0[:, 1] * v2[..., 0]) / det
    inside = (u >= -1e-9) & (v >= -1e-9) & (u + v <= 1 + 1e-9)
    z = a[:, 2] + u * (b - a)[:, 2] + v * (c - a)[:, 2]
    return np.where(inside, z, -np.inf)


def terrain_grid(
    mesh: trimesh.Trimesh,
    ground_plane: bool,
    spacing: float = 0.02,
    margin: float = 0.3,
    max_nodes: int = 8_000_000,
) -> SdfGrid:
    """One SDF grid of a whole terrain: its bounding box (with the floor z = 0 when
    ground_plane) grown by margin, at spacing h, coarsened to h' = h * c when the box would
    need more than max_nodes nodes (c the smallest factor that fits, node count ~ V / h'^3).

    Interpolation error inside the box: at most h' * sqrt(3) / 2 (at edges and corners; exact
    on planar parts, see sdf.py), 1.73 cm at h' = 2 cm, 0.87 cm at 1 cm. Outside the box the
    lookup extrapolates along the normal at the box face, which is exact for the floor that
    continues around the terrain (margin > 0 keeps the terrain's edges off the box faces).
    """
    if not (spacing > 0 and margin >= 0 and max_nodes >= 8):
        raise ValueError(
            f"terrain grid needs spacing > 0, margin >= 0, max_nodes >= 8; got {spacing}, {margin}, {max_nodes}"
        )
    lower, upper = np.array(mesh.bounds[0], float), np.array(mesh.bounds[1], float)
    if ground_plane:
        lower[2], upper[2] = min(lower[2], 0.0), max(upper[2], 0.0)
    lower, upper = lower - margin, upper + margin
    h = float(spacing)
    while np.prod(np.ceil((upper - lower) / h) + 1) > max_nodes:
        h *= 1.05
    lower, upper = region_of_interest(np.stack([lower, upper]), 0.0, h)
    return build_sdf_grid(mesh, lower, upper, h, ground_plane=ground_plane)


@dataclass(frozen=True, eq=False)
class Terrain:
    """The scene's ground: flat (mesh None: the plane z = 0) or a mesh with its SDF grid.

    mesh: the terrain mesh (already scaled), or None for flat ground;
    grid: the SDF grid of mesh over the motion's region (None when flat);
    ground_plane: whether the grid includes the half-space z <= 0 (boxes on a floor).
    """

    mesh: trimesh.Trimesh | None = None
    grid: SdfGrid | None = None
    ground_plane: bool = True

    def __post_init__(self):
        if (self.mesh is None) != (self.grid is None):
            raise ValueError("Terrain needs both a mesh and its grid, or neither (flat ground)")

    @property
    def is_flat(self) -> bool:
        return self.mesh is None

    @classmethod
    def flat(cls) -> Terrain:
        """Flat ground z = 0."""
        return cls()

    @classmethod
    def from_mesh(
        cls,
        mesh: trimesh.Trimesh,
        points: np.ndarray,
        margin: float = 0.3,
        spacing: float = 0.02,
        ground_plane: bool | None = None,
    ) -> Terrain:
        """A mesh terrain whose grid covers the bounding box of points (..., 3) (the motion's
        keypoints) grown by margin, at the given node spacing.

        ground_plane None: True for a closed (watertight) mesh, taken as solids standing on the
        floor z = 0; False for an open surface, taken as the floor itself.
        """
        if ground_plane is None:
            ground_plane = bool(mesh.is_watertight)
        lower, upper = region_of_interest(points, margin, spacing)
        grid = build_sdf_grid(mesh, lower, upper, spacing, ground_plane=ground_plane)
        return cls(mesh=mesh, grid=grid, ground_plane=ground_plane)

    def lookup(self, points: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Signed distance (...,) and unit normal (..., 3) at points (..., 3) (JAX)."""
        if self.grid is None:
            return flat_ground_lookup(points)
        return sdf_lookup(self.grid, points)


LOOKUP_CHUNK = 8192  # points per call of grid_distance's jitted lookup


@jax.jit
def _grid_distance(grid: SdfGrid, points: jax.Array) -> jax.Array:
    return sdf_lookup(grid, points)[0]


def grid_distance(terrain: Terrain | None, points: np.ndarray) -> np.ndarray:
    """Signed distance (...,) of points (..., 3) to the terrain (None or flat: z), from its SDF
    grid (terrain_distance gives the exact distance to the mesh).

    A mesh terrain is looked up by one jitted sdf_lookup over chunks of LOOKUP_CHUNK points
    (the last one padded), so it compiles once per grid shape, not once per array shape.
    """
    points = np.asarray(points)
    if terrain is None or terrain.is_flat:
        return points[..., 2]
    flat = points.reshape(-1, 3).astype(np.float32)
    padded = np.zeros((-(-len(flat) // LOOKUP_CHUNK) * LOOKUP_CHUNK, 3), np.float32)
    padded[: len(flat)] = flat
    # the grid on the device once: a numpy grid (tens of MB) passed to each call is copied by
    # each, and the calls run asynchronously, so hundreds of copies would be held at once
    grid = jax.device_put(terrain.grid)
    chunks = [_grid_distance(grid, padded[i : i + LOOKUP_CHUNK]) for i in range(0, len(padded), LOOKUP_CHUNK)]
    distance = np.concatenate([np.asarray(c, dtype=np.float64) for c in chunks])[: len(flat)]
    return distance.reshape(points.shape[:-1])
