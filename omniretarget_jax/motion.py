"""Source motion clips (MotionData), their validation, and host-side preparation.

All arrays are numpy on the host. Positions are in a +Z-up world frame, in metres.
Quaternions are unit wxyz.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from omniretarget_jax.body.names import SMPLX_BODY_JOINTS
from omniretarget_jax.scene.objects import ObjectTrack


@dataclass(frozen=True, eq=False)
class MotionData:
    """One source clip: T frames of J named 3-D targets.

    positions: (T, J, 3) float64, world frame, metres, +Z up.
    target_names: (J,) unique names.
    framerate: frames per second, > 0.
    root_orientations: (T, 4) unit wxyz quaternions, or None.
    root_translations: (T, 3), or None.
    human_height: source height in metres when known (from a body model), or None.
    metadata: free-form information about the clip.
    source_path: the file the clip came from, used in error messages.
    object_points: (T, N, 3) world points of a moving object (samples of its surface), or
    None. They join the interaction mesh as scene points, so the hands keep their relation to
    the object.
    object_track: the object's mesh and per-frame pose (scene.objects.ObjectTrack, T frames),
    or None (points only); needs object_points.
    """

    positions: np.ndarray
    target_names: tuple[str, ...]
    framerate: float
    root_orientations: np.ndarray | None = None
    root_translations: np.ndarray | None = None
    human_height: float | None = None
    metadata: dict = field(default_factory=dict)
    source_path: str | None = None
    object_points: np.ndarray | None = None
    object_track: ObjectTrack | None = None

    def __post_init__(self) -> None:
        source_path = None if self.source_path is None else str(self.source_path)
        object.__setattr__(self, "source_path", source_path)
        src = self.source

        try:
            positions = np.array(self.positions, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{src}: positions are not a numeric array: {exc}") from None
        if positions.ndim != 3 or positions.shape[-1] != 3:
            raise ValueError(f"{src}: positions must have shape (T, J, 3), got {positions.shape}")
        num_frames, num_targets = positions.shape[:2]
        if num_frames < 2:
            raise ValueError(f"{src}: a motion needs at least 2 frames, got {num_frames}")
        if num_targets < 1:
            raise ValueError(f"{src}: a motion needs at least 1 target, got 0")

        if isinstance(self.target_names, str):
            raise ValueError(f"{src}: target_names must be a sequence of names, not a string")
        names = tuple(str(name) for name in self.target_names)
        if len(names) != num_targets:
            raise ValueError(
                f"{src}: {len(names)} target names for {num_targets} targets in positions"
            )
        duplicates = sorted(name for name, count in Counter(names).items() if count > 1)
        if duplicates:
            raise ValueError(f"{src}: duplicate target names: {duplicates}")

        bad = ~np.isfinite(positions)
        if bad.any():
            frame, joint, _ = np.argwhere(bad)[0]
            raise ValueError(
                f"{src}: non-finite position at frame {frame}, target {names[joint]!r}"
                f" ({int(bad.any(axis=2).sum())} bad frame-target entries in all)"
            )

        try:
            framerate = float(self.framerate)
        except (TypeError, ValueError):
            raise ValueError(f"{src}: framerate must be a number, got {self.framerate!r}") from None
        if not np.isfinite(framerate) or framerate <= 0.0:
            raise ValueError(f"{src}: framerate must be finite and > 0, got {framerate}")

        root_orientations = _optional_array(
            src, "root_orientations", self.root_orientations, (num_frames, 4)
        )
        if root_orientations is not None:
            norms = np.linalg.norm(root_orientations, axis=1)
            if (norms < 1e-9).any():
                frame = int(np.argmax(norms < 1e-9))
                raise ValueError(f"{src}: zero root orientation quaternion at frame {frame}")
            root_orientations = root_orientations / norms[:, None]
        root_translations = _optional_array(
            src, "root_translations", self.root_translations, (num_frames, 3)
        )

        human_height = self.human_height
        if human_height is not None:
            human_height = float(human_height)
            if not np.isfinite(human_height) or human_height <= 0.0:
                raise ValueError(f"{src}: human_height must be finite and > 0, got {human_height}")

        object_points = None
        if self.object_points is not None:
            try:
                object_points = np.array(self.object_points, dtype=np.float64)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"{src}: object_points is not a numeric array: {exc}") from None
            if object_points.ndim != 3 or object_points.shape[0] != num_frames or object_points.shape[2] != 3:
                raise ValueError(
                    f"{src}: object_points must have shape ({num_frames}, N, 3), got {object_points.shape}"
                )
            if object_points.shape[1] < 1:
                raise ValueError(f"{src}: object_points must hold at least 1 point per frame, got 0")
            bad = ~np.isfinite(object_points)
            if bad.any():
                frame = int(np.argwhere(bad)[0][0])
                raise ValueError(f"{src}: non-finite object_points at frame {frame}")
        if self.object_track is not None:
            if not isinstance(self.object_track, ObjectTrack):
                raise ValueError(
                    f"{src}: object_track must be a scene.objects.ObjectTrack, got {type(self.object_track).__name__}"
                )
            if object_points is None:
                raise ValueError(f"{src}: object_track needs object_points (samples of the object)")
            if self.object_track.num_frames != num_frames:
                raise ValueError(
                    f"{src}: object_track has {self.object_track.num_frames} frames, positions {num_frames}"
                )

        object.__setattr__(self, "positions", positions)
        object.__setattr__(self, "object_points", object_points)
        object.__setattr__(self, "target_names", names)
        object.__setattr__(self, "framerate", framerate)
        object.__setattr__(self, "root_orientations", root_orientations)
        object.__setattr__(self, "root_translations", root_translations)
        object.__setattr__(self, "human_height", human_height)
        object.__setattr__(self, "metadata", dict(self.metadata))

    @property
    def source(self) -> str:
        """The clip's origin for messages: its source_path, else "motion"."""
        return self.source_path if self.source_path is not None else "motion"

    @property
    def num_frames(self) -> int:
        return int(self.positions.shape[0])

    @property
    def has_object(self) -> bool:
        """Whether the clip carries object points."""
        return self.object_points is not None

    @property
    def num_targets(self) -> int:
        return int(self.positions.shape[1])

    @property
    def duration(self) -> float:
        """Time of the last frame in seconds, (T - 1) / framerate."""
        return (self.num_frames - 1) / self.framerate

    def index_of(self, name: str) -> int:
        """Index of a target name; KeyError listing the known names."""
        try:
            return self.target_names.index(name)
        except ValueError:
            raise KeyError(
                f"{self.source}: unknown target {name!r}; known targets: {list(self.target_names)}"
            ) from None

    def indices_of(self, names: Sequence[str]) -> np.ndarray:
        """Indices (K,) of several target names; KeyError listing the known names."""
        if isinstance(names, str):
            names = [names]
        return np.array([self.index_of(name) for name in names], dtype=np.int64)


def _optional_array(
    src: str, label: str, value: Any, shape: tuple[int, int]
) -> np.ndarray | None:
    """Validate an optional per-frame array: float64 of the given shape and finite."""
    if value is None:
        return None
    try:
        array = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{src}: {label} is not a numeric array: {exc}") from None
    if array.shape != shape:
        raise ValueError(f"{src}: {label} must have shape {shape}, got {array.shape}")
    bad = ~np.isfinite(array)
    if bad.any():
        frame = int(np.argwhere(bad)[0][0])
        raise ValueError(f"{src}: non-finite {label} at frame {frame}")
    return array


def default_target_names(num_targets: int) -> tuple[str, ...]:
    """Names for J unnamed targets: the SMPL-X body joints when J >= 22, then "joint_<i>".

    J == 22: SMPLX_BODY_JOINTS; J > 22: those 22 then "joint_22", "joint_23", ...;
    J < 22: "joint_0", "joint_1", ...
    """
    body = len(SMPLX_BODY_JOINTS)
    if num_targets >= body:
        return SMPLX_BODY_JOINTS + tuple(f"joint_{i}" for i in range(body, num_targets))
    return tuple(f"joint_{i}" for i in range(num_targets))


DEFAULT_FRAMERATE = 30.0


def as_motion_data(
    motion: Any,
    *,
    target_names: Sequence[str] | None = None,
    framerate: float | None = None,
) -> MotionData:
    """Coerce a clip to MotionData.

    motion: a MotionData; an object with a .load() method returning MotionData (a data source);
    a (T, J, 3) array; or a str/Path to a .npy file holding (T, J, 3).
    target_names / framerate: override those of a MotionData, or name an array's targets
    (default: default_target_names(J)) and give its rate (default 30.0).
    """
    if isinstance(motion, MotionData):
        changes: dict[str, Any] = {}
        if target_names is not None:
            changes["target_names"] = tuple(target_names)
        if framerate is not None:
            changes["framerate"] = framerate
        return dataclasses.replace(motion, **changes) if changes else motion

    if not isinstance(motion, (str, Path, np.ndarray)) and callable(getattr(motion, "load", None)):
        loaded = motion.load()
        if not isinstance(loaded, MotionData):
            raise TypeError(
                f"{type(motion).__name__}.load() returned {type(loaded).__name__}, not MotionData"
            )
        return as_motion_data(loaded, target_names=target_names, framerate=framerate)

    source_path = None
    if isinstance(motion, (str, Path)):
        source_path = str(motion)
        array = _load_npy(Path(motion))
    else:
        try:
            array = np.asarray(motion, dtype=np.float64)
        except (TypeError, ValueError):
            raise TypeError(
                "motion must be MotionData, a data source with .load(), a (T, J, 3) array"
                f" or a path to a .npy file, got {type(motion).__name__}"
            ) from None

    src = source_path or "motion"
    if array.ndim != 3 or array.shape[-1] != 3:
        raise ValueError(f"{src}: expected positions of shape (T, J, 3), got {array.shape}")
    if target_names is None:
        names = default_target_names(array.shape[1])
    else:
        names = tuple(target_names)
    return MotionData(
        positions=array,
        target_names=names,
        framerate=DEFAULT_FRAMERATE if framerate is None else framerate,
        source_path=source_path,
    )


def _load_npy(path: Path) -> np.ndarray:
    """Read a .npy file of numbers; errors name the file."""
    if path.suffix.lower() != ".npy":
        raise ValueError(
            f"{path}: only .npy files of (T, J, 3) positions are read directly;"
            " use a data source for other formats"
        )
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    try:
        array = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: cannot read as a .npy array: {exc}") from None
    if not isinstance(array, np.ndarray) or not np.issubdtype(array.dtype, np.number):
        dtype = getattr(array, "dtype", None)
        raise ValueError(f"{path}: expected a numeric array, got dtype {dtype}")
    return array.astype(np.float64)


def resample(motion: MotionData, framerate: float) -> MotionData:
    """Resample to a new rate at times 0, 1/f, 2/f, ... <= the last frame's time.

    Positions, root translations, object points and the object's translations and scales are
    interpolated linearly, root orientations and object rotations by shortest-path slerp. The
    same MotionData is returned when the rate already matches.
    """
    framerate = float(framerate)
    if not np.isfinite(framerate) or framerate <= 0.0:
        raise ValueError(
            f"{motion.source}: resample framerate must be finite and > 0, got {framerate}"
        )
    if abs(framerate - motion.framerate) <= 1e-9:
        return motion
    i0, w = resample_weights(motion.num_frames, motion.framerate, framerate, motion.source)

    def lerp(values: np.ndarray) -> np.ndarray:
        shape = (-1,) + (1,) * (values.ndim - 1)
        return values[i0] * (1.0 - w).reshape(shape) + values[i0 + 1] * w.reshape(shape)

    orientations = None
    if motion.root_orientations is not None:
        q = motion.root_orientations
        orientations = slerp(q[i0], q[i0 + 1], w)
    translations = None if motion.root_translations is None else lerp(motion.root_translations)
    object_points = None if motion.object_points is None else lerp(motion.object_points)
    track = motion.object_track
    if track is not None:
        xyzw = Rotation.from_matrix(track.rotations).as_quat()
        wxyz = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1)
        q = slerp(wxyz[i0], wxyz[i0 + 1], w)
        track = dataclasses.replace(
            track,
            rotations=Rotation.from_quat(np.concatenate([q[:, 1:], q[:, :1]], axis=1)).as_matrix(),
            translations=lerp(track.translations),
            scales=lerp(track.scales),
        )
    return dataclasses.replace(
        motion,
        positions=lerp(motion.positions),
        framerate=framerate,
        root_orientations=orientations,
        root_translations=translations,
        object_points=object_points,
        object_track=track,
    )


def resample_weights(
    num_frames: int, framerate: float, new_framerate: float, source: str = "motion"
) -> tuple[np.ndarray, np.ndarray]:
    """Interpolation of T frames at framerate onto times 0, 1/f', 2/f', ... <= (T - 1) / f.

    Returns (i0, w), both (T',): new frame n lies between old frames i0[n] and i0[n] + 1 at
    fraction w[n] in [0, 1], i.e. x'_n = (1 - w_n) x_{i0_n} + w_n x_{i0_n + 1}. Sample
    coordinates within 1e-9 of an integer are snapped to it, so aligned rates copy frames.
    Raises ValueError (naming source) when fewer than 2 frames would remain.
    """
    ratio = float(framerate) / float(new_framerate)
    last = int(num_frames) - 1
    count = int(np.floor(last / ratio + 1e-9)) + 1
    if count < 2:
        needed = int(np.ceil(ratio * (1 - 1e-9))) + 1  # the least T with count >= 2
        raise ValueError(
            f"{source}: clip of {num_frames} frames at {framerate:g} fps is too short to resample to"
            f" {new_framerate:g} fps: it spans {last / framerate:.4g} s and gives {count} frame, and a"
            f" motion needs at least 2 (one 1/{new_framerate:g} s step); at {framerate:g} fps that is"
            f" at least {needed} frames"
        )
    u = np.arange(count) * ratio
    nearest = np.round(u)
    u = np.where(np.abs(u - nearest) < 1e-9, nearest, u)
    u = np.minimum(u, last)
    i0 = np.minimum(np.floor(u).astype(np.int64), last - 1)
    return i0, u - i0


def slerp(q0: np.ndarray, q1: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Shortest-path spherical interpolation of unit quaternions (N, 4) by weights (N,)."""
    q0 = np.asarray(q0, dtype=np.float64)
    q1 = np.asarray(q1, dtype=np.float64)
    w = np.asarray(w, dtype=np.float64)[:, None]
    dot = np.sum(q0 * q1, axis=1, keepdims=True)
    q1 = np.where(dot < 0.0, -q1, q1)
    dot = np.abs(dot)
    angle = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_angle = np.sin(angle)
    small = sin_angle < 1e-9
    safe = np.where(small, 1.0, sin_angle)
    a = np.where(small, 1.0 - w, np.sin((1.0 - w) * angle) / safe)
    b = np.where(small, w, np.sin(w * angle) / safe)
    out = a * q0 + b * q1
    return out / np.linalg.norm(out, axis=1, keepdims=True)


GROUND_PERCENTILE = 20.0  # percent of the stance frames whose lowest sole may end below its support
GROUND_PASSES, GROUND_TOLERANCE = 5, 1e-4  # ground()'s re-queries of the support (m)
DEEP_SOLE = 0.05  # metres: a sole point deeper than this in the scene after grounding is warned of


def horizontal_speed(points: np.ndarray, framerate: float) -> np.ndarray:
    """(T, F) horizontal speed (m/s) of points (T, F, 3): |d(x, y)/dt| by central differences
    (one-sided at the ends)."""
    return np.linalg.norm(np.gradient(points[..., :2], axis=0), axis=-1) * framerate


def robust_offset(gaps: np.ndarray, stance: np.ndarray, percentile: float = GROUND_PERCENTILE) -> float:
    """The shift that grounds a clip: the percentile over frames of each frame's lowest stance
    gap, min over feet f in stance of gaps (T, F) (NaN: no support below that foot). Frames
    without a stance foot are left out (all frames when no frame has one); a low percentile,
    not the minimum, so a few frames with a foot deep in the scene move nothing."""
    gaps = np.asarray(gaps, dtype=np.float64)
    stance = np.asarray(stance, bool) & np.isfinite(gaps)
    if not stance.any():
        stance = np.isfinite(gaps)
    if not stance.any():
        raise ValueError("no foot has a support surface below it in any frame")
    lowest = np.where(stance, gaps, np.inf).min(axis=1)
    return float(np.percentile(lowest[np.isfinite(lowest)], percentile))


def frame_ranges(frames: np.ndarray) -> str:
    """Sorted frame indices as ranges: [3, 4, 5, 9] -> "3-5, 9"."""
    frames = np.asarray(frames, dtype=np.int64)
    breaks = np.flatnonzero(np.diff(frames) > 1)
    starts = np.r_[frames[:1], frames[breaks + 1]]
    ends = np.r_[frames[breaks], frames[-1:]]
    return ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in zip(starts, ends))


def ground(
    motion: MotionData,
    foot_names: Sequence[str],
    foot_heights=None,
    support=None,
    distance=None,
    stance_speed: float = 0.3,
    percentile: float = GROUND_PERCENTILE,
) -> tuple[MotionData, float]:
    """Shift the clip down by offset so that its feet stand on the support under them. With
    s_tf = p_tf - h_f e_z the sole point under foot target f (where the sole is when the foot
    stands flat) and g_tf = s_tf,z - support(s_tf) its gap above the surface straight below,

        offset = the percentile over stance frames t of min over feet f in stance of g_tf

    (robust_offset), a foot being in stance while its horizontal speed is below stance_speed
    (m/s). support(points (N, 3)) -> (N,) z of the surface below (NaN: none;
    scene.terrain.Terrain.support), None for flat ground (z = 0). As support depends on
    where the soles are, it is queried again at the shifted soles, GROUND_PASSES times at
    most, until the offset changes by less than GROUND_TOLERANCE. foot_heights: (F,) h_f in
    metres, one per name (default 0).

    Frames whose sole points end deeper than DEEP_SOLE in the scene, by distance(points
    (N, 3)) -> (N,) signed distance (None: z), are named in a warning.

    Returns (shifted motion, offset), the offset being subtracted from every z of positions,
    root translations, object points and object translations.
    """
    indices = motion.indices_of(foot_names)
    if indices.size == 0:
        raise ValueError(f"{motion.source}: ground needs at least one foot target name")
    soles = motion.positions[:, indices].copy()  # (T, F, 3)
    soles[..., 2] -= 0.0 if foot_heights is None else np.asarray(foot_heights, dtype=np.float64)
    stance = horizontal_speed(soles, motion.framerate) < stance_speed
    offset = 0.0
    for _ in range(GROUND_PASSES):
        lowered = soles - [0.0, 0.0, offset]
        below = 0.0 if support is None else support(lowered.reshape(-1, 3)).reshape(stance.shape)
        try:
            step = robust_offset(lowered[..., 2] - below, stance, percentile)
        except ValueError as err:
            raise ValueError(f"{motion.source}: cannot ground the clip: {err} ({list(foot_names)})") from None
        offset += step
        if support is None or abs(step) < GROUND_TOLERANCE:
            break
    lowered = soles - [0.0, 0.0, offset]
    depth = -(lowered[..., 2] if distance is None else distance(lowered.reshape(-1, 3)).reshape(stance.shape))
    deep = np.flatnonzero(depth.max(axis=1) > DEEP_SOLE)
    if deep.size:
        warnings.warn(
            f"{motion.source}: the source's soles go up to {100 * depth.max():.0f} cm into the scene"
            f" (more than {100 * DEEP_SOLE:.0f} cm) in {deep.size} frames at {motion.framerate:g} frames/s:"
            f" {frame_ranges(deep)}",
            stacklevel=2,
        )
    positions = motion.positions.copy()
    positions[..., 2] -= offset
    translations = None
    if motion.root_translations is not None:
        translations = motion.root_translations.copy()
        translations[:, 2] -= offset
    object_points = None
    if motion.object_points is not None:
        object_points = motion.object_points.copy()
        object_points[..., 2] -= offset
    track = None if motion.object_track is None else motion.object_track.shifted([0.0, 0.0, -offset])
    shifted = dataclasses.replace(
        motion,
        positions=positions,
        root_translations=translations,
        object_points=object_points,
        object_track=track,
    )
    return shifted, offset


def scale(motion: MotionData, factor: float) -> MotionData:
    """Scale positions, root translations, human_height, object points and the object's
    translations and scales by factor (> 0) about the origin (the object mesh is unchanged)."""
    factor = float(factor)
    if not np.isfinite(factor) or factor <= 0.0:
        raise ValueError(f"{motion.source}: scale factor must be finite and > 0, got {factor}")
    translations = None if motion.root_translations is None else motion.root_translations * factor
    height = None if motion.human_height is None else motion.human_height * factor
    object_points = None if motion.object_points is None else motion.object_points * factor
    track = None if motion.object_track is None else motion.object_track.scaled(factor)
    return dataclasses.replace(
        motion,
        positions=motion.positions * factor,
        root_translations=translations,
        human_height=height,
        object_points=object_points,
        object_track=track,
    )


def estimate_source_height(
    motion: MotionData,
    head: str,
    feet: Sequence[str],
    head_top_offset: float = 0.12,
    clip: tuple[float, float] = (1.4, 2.2),
) -> float:
    """Source height in metres (the OmniRetarget preprocessing).

    motion.human_height when set; else the maximum over frames of (head z - that frame's lowest
    foot z) + head_top_offset, clipped to [clip[0], clip[1]].
    """
    if motion.human_height is not None:
        return float(motion.human_height)
    head_z = motion.positions[:, motion.index_of(head), 2]
    foot_indices = motion.indices_of(feet)
    if foot_indices.size == 0:
        raise ValueError(f"{motion.source}: estimate_source_height needs at least one foot name")
    lowest_foot_z = motion.positions[:, foot_indices, 2].min(axis=1)
    height = float(np.max(head_z - lowest_foot_z)) + float(head_top_offset)
    return float(np.clip(height, clip[0], clip[1]))
