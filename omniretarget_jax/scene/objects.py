"""A moving object of the scene (a box carried, a lamp pushed): its mesh and per-frame pose.

The mesh is given in the object's own frame. At frame t the object is posed by a rotation
R_t (3, 3), a translation p_t (3,) and a uniform scale c_t > 0, so a point v of the object
frame lies at

    x_t(v) = c_t R_t v + p_t          (world frame, +Z up, metres)

and a world point x maps back to v = R_t^T (x - p_t) / c_t. Scaling the world by s about the
origin (source to robot size) scales translations and scales: p_t -> s p_t, c_t -> s c_t; the
mesh itself is never changed. Shifting the world (grounding) moves p_t only.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .sdf import SdfGrid, build_sdf_grid, mesh_signed_distance

if TYPE_CHECKING:
    import trimesh

OBJECT_MESH_SUFFIXES = (".obj", ".stl", ".ply", ".glb", ".gltf")
ROTATION_TOLERANCE = 1e-4  # |R^T R - I| and |det R - 1| allowed of a rotation matrix


@dataclass(frozen=True, eq=False)
class ObjectTrack:
    """One object's mesh (in its own frame) and its pose over T frames.

    name: the object's name (file names of exports); mesh: trimesh.Trimesh, object frame;
    rotations: (T, 3, 3) proper rotation matrices R_t; translations: (T, 3) p_t;
    scales: (T,) c_t > 0 (ones when None). Validated on construction; errors name `source`.
    """

    name: str
    mesh: trimesh.Trimesh
    rotations: np.ndarray
    translations: np.ndarray
    scales: np.ndarray | None = None
    source: str = "object"

    def __post_init__(self) -> None:
        src = f"{self.source}: object {self.name!r}"
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"{self.source}: object name must be a non-empty string, got {self.name!r}")
        check_object_mesh(self.mesh, src)
        rotations = _array(src, "rotations", self.rotations, (None, 3, 3))
        num_frames = rotations.shape[0]
        translations = _array(src, "translations", self.translations, (num_frames, 3))
        if self.scales is None:
            scales = np.ones(num_frames)
        else:
            scales = _array(src, "scales", self.scales, (num_frames,))
            if (scales <= 0).any():
                frame = int(np.argmax(scales <= 0))
                raise ValueError(f"{src}: scales must be > 0, got {scales[frame]} at frame {frame}")
        orthogonality = np.abs(np.swapaxes(rotations, 1, 2) @ rotations - np.eye(3)).max(axis=(1, 2))
        determinant = np.abs(np.linalg.det(rotations) - 1.0)
        bad = (orthogonality > ROTATION_TOLERANCE) | (determinant > ROTATION_TOLERANCE)
        if bad.any():
            frame = int(np.argmax(bad))
            raise ValueError(
                f"{src}: rotations[{frame}] is not a rotation matrix"
                f" (|R^T R - I| = {orthogonality[frame]:.2g}, det = {np.linalg.det(rotations[frame]):.6g})"
            )
        object.__setattr__(self, "rotations", rotations)
        object.__setattr__(self, "translations", translations)
        object.__setattr__(self, "scales", scales)

    @property
    def num_frames(self) -> int:
        return int(self.rotations.shape[0])

    def to_world(self, points: np.ndarray) -> np.ndarray:
        """World points (T, N, 3) of object-frame points (N, 3): c_t R_t v + p_t."""
        local = np.asarray(points, dtype=np.float64)
        rotated = np.einsum("tij,nj->tni", self.rotations, local)
        return self.scales[:, None, None] * rotated + self.translations[:, None, :]

    def to_object(self, points: np.ndarray) -> np.ndarray:
        """Object-frame points (T, N, 3) of world points (T, N, 3): R_t^T (x - p_t) / c_t."""
        world = np.asarray(points, dtype=np.float64) - self.translations[:, None, :]
        return np.einsum("tji,tnj->tni", self.rotations, world) / self.scales[:, None, None]

    def scaled(self, factor: float) -> ObjectTrack:
        """The object in a world scaled by factor about the origin: p_t, c_t times factor."""
        return dataclasses.replace(
            self, translations=self.translations * factor, scales=self.scales * factor
        )

    def shifted(self, offset: np.ndarray) -> ObjectTrack:
        """The object in a world shifted by offset (3,): p_t + offset."""
        return dataclasses.replace(self, translations=self.translations + np.asarray(offset, float))

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """Exact signed distance (T, N) of world points (T, N, 3) to the posed object (host,
        libigl; positive outside): c_t * sdf_mesh(R_t^T (x - p_t) / c_t)."""
        points = np.asarray(points, dtype=np.float64)
        frames = np.repeat(np.arange(self.num_frames), points.shape[1])
        return self.distance_at(points.reshape(-1, 3), frames).reshape(points.shape[:2])

    def distance_at(self, points: np.ndarray, frames: np.ndarray) -> np.ndarray:
        """Signed distance (M,) of world points (M, 3), point m taken at frame frames[m]."""
        frames = np.asarray(frames)
        world = np.asarray(points, dtype=np.float64) - self.translations[frames]
        local = np.einsum("mji,mj->mi", self.rotations[frames], world) / self.scales[frames, None]
        distance, _ = mesh_signed_distance(self.mesh, local)
        return distance * self.scales[frames]


def object_grid(mesh: trimesh.Trimesh, nodes: int = 48, margin: float = 0.25) -> SdfGrid:
    """The SdfGrid of an object mesh in its own frame: a cube of nodes^3 nodes (the same shape
    for every object, so one compiled solver serves them all) centred on the mesh's bounding
    box, of side L = (1 + 2 margin) * its largest extent; spacing h = L / (nodes - 1).

    Inside the cube the lookup is within h sqrt(3) / 2 of the exact distance (exact where the
    surface is planar over a cell: a box's faces away from its edges); outside it extrapolates
    along the normal at the cube face (scene/sdf.py), which only serves points more than
    margin * extent away, where the constraint is inactive.
    """
    if nodes < 2:
        raise ValueError(f"object grid needs at least 2 nodes per axis, got {nodes}")
    low, high = np.asarray(mesh.bounds[0], float), np.asarray(mesh.bounds[1], float)
    side = (1.0 + 2.0 * margin) * float(np.max(high - low))
    spacing = side / (nodes - 1)
    lower = 0.5 * (low + high) - 0.5 * side
    return build_sdf_grid(mesh, lower, lower + side - 0.5 * spacing, spacing)


def sample_object_points(mesh: trimesh.Trimesh, count: int, seed: int = 0) -> np.ndarray:
    """(count, 3) seeded, area-weighted samples of the mesh surface, in the object frame."""
    import trimesh
    if count < 1:
        raise ValueError(f"object sample count must be >= 1, got {count}")
    points, _ = trimesh.sample.sample_surface(mesh, int(count), seed=seed)
    return np.asarray(points, dtype=np.float64)


def check_object_mesh(mesh, where: str) -> None:
    """ValueError (naming where) unless mesh is a trimesh.Trimesh with faces and finite vertices."""
    import trimesh
    if not isinstance(mesh, trimesh.Trimesh):
        raise ValueError(f"{where}: the mesh must be a trimesh.Trimesh, got {type(mesh).__name__}")
    if len(mesh.vertices) == 0 or len(mesh.faces) == 0:
        raise ValueError(f"{where}: the mesh is empty ({len(mesh.vertices)} vertices, {len(mesh.faces)} faces)")
    if not np.isfinite(mesh.vertices).all():
        raise ValueError(f"{where}: the mesh has non-finite vertex coordinates")


def load_object_mesh(path: str | Path) -> trimesh.Trimesh:
    """An object mesh file (.obj, .stl, .ply, .glb, .gltf) as one triangle mesh, in its own frame.

    FileNotFoundError for a missing file; ValueError naming the file for another suffix, an
    unreadable file or an empty mesh.
    """
    import trimesh
    path = Path(path).expanduser()
    if not path.is_file():
        raise FileNotFoundError(f"object mesh file not found: {path}")
    suffix = path.suffix.lower()
    if suffix not in OBJECT_MESH_SUFFIXES:
        raise ValueError(f"object mesh {path}: unsupported file type {suffix!r}; expected one of {', '.join(OBJECT_MESH_SUFFIXES)}")
    try:
        mesh = trimesh.load(str(path), file_type=suffix[1:], force="mesh")
    except Exception as error:
        raise ValueError(f"object mesh {path} could not be read: {error}") from None
    check_object_mesh(mesh, f"object mesh {path}")
    return mesh


def _array(src: str, key: str, value, shape: tuple) -> np.ndarray:
    """value as finite float64 of shape (None: any size); errors name src and key."""
    try:
        array = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{src}: {key} is not a numeric array: {error}") from None
    if array.ndim != len(shape) or any(want is not None and got != want for got, want in zip(array.shape, shape)):
        expected = "(" + ", ".join("T" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{src}: {key} must have shape {expected}, got {array.shape}")
    bad = ~np.isfinite(array)
    if bad.any():
        raise ValueError(f"{src}: non-finite {key} at frame {int(np.argwhere(bad)[0][0])}")
    return array
