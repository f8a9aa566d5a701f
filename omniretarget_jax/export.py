"""Output formats and their writers. Every file is written under a temporary name and
renamed, so an interrupted run never leaves a partial file behind.

Formats (rows of qpos (T, 7 + DOF) are [base xyz, base quaternion wxyz, joint angles]):

- "seed", <stem>.npz: framerate (), joint_names (DOF,), joint_pos (T, DOF), base_pos_w (T, 3),
  base_quat_w (T, 4) wxyz; at the solver rate.
- "beyondmimic", <stem>_beyondmimic.npz, what whole-body-tracking trainers read (BeyondMimic,
  mjlab, holosoma): fps (1,) int, joint_names (DOF,), body_names (B,), joint_pos and
  joint_vel (T', DOF), body_pos_w (T', B, 3), body_quat_w (T', B, 4) wxyz, body_lin_vel_w and
  body_ang_vel_w (T', B, 3); resampled to fps (default 50), all B = nbody - 1 robot bodies in
  MuJoCo order (body 0 is the root), world frame, from MuJoCo forward kinematics.
- "csv", <stem>.csv, what Unitree-style tools read (the LAFAN1 retargeting dataset layout):
  one row per frame, no header, comma-separated [base xyz, base quaternion xyzw, joint angles
  in qpos order]; resampled to fps (default 30).

Resampling (resample_qpos) interpolates base position and joints linearly and the base
quaternion by slerp at times 0, 1/fps, 2/fps, ... <= the clip's last time. Velocities are
finite differences at dt = 1/fps: central in the interior, one-sided at the two ends,

    v_t = (x_{t+1} - x_{t-1}) / (2 dt),     w_t = log(r_{t+1} r_{t-1}^-1) / (2 dt),

with log the rotation vector of a quaternion, so w is the angular velocity in the world frame.

Scaled objects (write_scaled_object, the CLI's --scaled-objects DIR): for a clip's object,
DIR/<object>.obj, its mesh in its own frame multiplied by the first frame's scale c_0 (the
object at robot size), and DIR/<object>_poses.json, per frame the translation p_t (3,), the
rotation matrix R_t (3, 3) and the scale c_t / c_0, such that a vertex v of the .obj lies at
(c_t / c_0) R_t v + p_t in the retargeted motion's world (robot-sized, grounded).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Sequence

import numpy as np
from scipy.spatial.transform import Rotation

# remove_stale_temporaries: the writers' clean-up, offered with them (cli.batch)
from .files import write_atomic_npz, write_atomic_text
from .motion import resample_weights, slerp
from .robot.bodies import body_poses
from .robot.model import body_names, joint_info

SUFFIX = "_retargeted.npz"  # the seed file's ending, by which result folders are searched
FORMATS = ("seed", "beyondmimic", "csv")
# File name endings after <name>_retargeted, per format.
FORMAT_SUFFIXES = {"seed": ".npz", "beyondmimic": "_beyondmimic.npz", "csv": ".csv"}
SEED_KEYS = ("framerate", "joint_names", "joint_pos", "base_pos_w", "base_quat_w")
BEYONDMIMIC_KEYS = (
    "fps",
    "joint_names",
    "body_names",
    "joint_pos",
    "joint_vel",
    "body_pos_w",
    "body_quat_w",
    "body_lin_vel_w",
    "body_ang_vel_w",
)
DEFAULT_BEYONDMIMIC_FPS = 50
DEFAULT_CSV_FPS = 30.0


def check_formats(formats) -> tuple[str, ...]:
    """The selected formats as a tuple without repeats; ValueError naming an unknown one."""
    formats = tuple(dict.fromkeys(formats))
    unknown = [f for f in formats if f not in FORMATS]
    if unknown or not formats:
        raise ValueError(f"--format: unknown or no output format {unknown}; choose from {list(FORMATS)}")
    return formats


def output_stem(path: str | os.PathLike) -> Path:
    """<folder>/<name>_retargeted from an output path: a format ending (_beyondmimic.npz, .npz,
    .csv) is removed, then _retargeted appended unless the name already ends with it."""
    path = Path(path)
    name = path.name
    for ending in sorted(FORMAT_SUFFIXES.values(), key=len, reverse=True):
        if name.endswith(ending):
            name = name[: -len(ending)]
            break
    if not name.endswith("_retargeted"):
        name += "_retargeted"
    return path.with_name(name)


def output_paths(path: str | os.PathLike, formats) -> dict[str, Path]:
    """{format: file} for an output path: output_stem(path) + the format's ending."""
    stem = output_stem(path)
    return {f: stem.with_name(stem.name + FORMAT_SUFFIXES[f]) for f in check_formats(formats)}


def retargeted_path(path: str | os.PathLike) -> Path:
    """The seed-format output path: the name normalised to end in _retargeted.npz."""
    return output_paths(path, ["seed"])["seed"]


def write_seed_npz(path, qpos: np.ndarray, joint_names, framerate: float) -> Path:
    """Write qpos (T, 7 + DOF) in the seed's npz schema to retargeted_path(path)."""
    qpos = np.asarray(qpos, dtype=np.float64)
    return write_atomic_npz(
        retargeted_path(path),
        framerate=np.float64(framerate),
        joint_names=np.asarray(list(joint_names), dtype=str),
        joint_pos=qpos[:, 7:],
        base_pos_w=qpos[:, :3],
        base_quat_w=qpos[:, 3:7],
    )


def read_seed_npz(path: str | os.PathLike) -> tuple[np.ndarray, tuple[str, ...], float]:
    """(qpos (T, 7 + DOF), joint names (DOF,), framerate) of a seed-schema npz.

    Raises FileNotFoundError for a missing file and ValueError naming the file and the key for
    an unreadable file, a missing key or arrays of the wrong shape.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"result file not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {key: data[key] for key in data.files}
    except Exception as error:  # noqa: BLE001 - any unreadable file gets the same message
        raise ValueError(f"{path}: not a readable .npz file ({type(error).__name__}: {error})") from None
    missing = [key for key in SEED_KEYS if key not in arrays]
    if missing:
        raise ValueError(f"{path}: missing key(s) {missing} of the seed schema (has: {sorted(arrays)})")
    joints, base, quat = arrays["joint_pos"], arrays["base_pos_w"], arrays["base_quat_w"]
    frames = len(joints)
    expected = {"joint_pos": (frames, len(arrays["joint_names"])), "base_pos_w": (frames, 3), "base_quat_w": (frames, 4)}
    for key, shape in expected.items():
        if np.shape(arrays[key]) != shape:
            raise ValueError(f"{path}: key {key!r} has shape {np.shape(arrays[key])}, expected {shape}")
    if np.shape(arrays["framerate"]) != () or not float(arrays["framerate"]) > 0:
        raise ValueError(f"{path}: key 'framerate' must be one positive number, got {arrays['framerate']!r}")
    qpos = np.concatenate([base, quat, joints], axis=1).astype(np.float64)
    if not np.all(np.isfinite(qpos)):
        raise ValueError(f"{path}: non-finite values in joint_pos, base_pos_w or base_quat_w")
    return qpos, tuple(str(n) for n in arrays["joint_names"]), float(arrays["framerate"])


def resample_qpos(qpos: np.ndarray, framerate: float, fps: float) -> np.ndarray:
    """qpos (T, 7 + DOF) at framerate resampled to fps: (T', 7 + DOF), base position and joints
    interpolated linearly, base quaternion by shortest-path slerp (the rows themselves when the
    rates match)."""
    qpos = np.asarray(qpos, dtype=np.float64)
    if not np.isfinite(fps) or fps <= 0:
        raise ValueError(f"output fps must be finite and > 0, got {fps}")
    if abs(float(fps) - float(framerate)) <= 1e-9:
        return qpos.copy()
    i0, w = resample_weights(len(qpos), framerate, fps, "retargeted motion")
    out = qpos[i0] * (1.0 - w)[:, None] + qpos[i0 + 1] * w[:, None]
    out[:, 3:7] = slerp(qpos[i0, 3:7], qpos[i0 + 1, 3:7], w)
    return out


def linear_velocity(x: np.ndarray, dt: float) -> np.ndarray:
    """dx/dt (T, ...) of samples x (T, ...) at spacing dt: central differences inside,
    one-sided at the ends (np.gradient); zeros for a single frame."""
    x = np.asarray(x, dtype=np.float64)
    return np.gradient(x, dt, axis=0) if len(x) > 1 else np.zeros_like(x)


def angular_velocity(quat_wxyz: np.ndarray, dt: float) -> np.ndarray:
    """World-frame angular velocity (T, ..., 3) of unit quaternions (T, ..., 4) wxyz at spacing
    dt: log(r_{t+1} r_{t-1}^-1) / (2 dt) inside, one-sided log(r_1 r_0^-1) / dt and
    log(r_{T-1} r_{T-2}^-1) / dt at the ends; zeros for a single frame."""
    q = np.asarray(quat_wxyz, dtype=np.float64)
    if len(q) < 2:
        return np.zeros(q.shape[:-1] + (3,))

    def log_between(later: np.ndarray, earlier: np.ndarray) -> np.ndarray:
        a = Rotation.from_quat(later[..., [1, 2, 3, 0]].reshape(-1, 4))
        b = Rotation.from_quat(earlier[..., [1, 2, 3, 0]].reshape(-1, 4))
        return (a * b.inv()).as_rotvec().reshape(later.shape[:-1] + (3,))

    omega = np.empty(q.shape[:-1] + (3,))
    omega[0] = log_between(q[1], q[0]) / dt
    omega[-1] = log_between(q[-1], q[-2]) / dt
    if len(q) > 2:
        omega[1:-1] = log_between(q[2:], q[:-2]) / (2.0 * dt)
    return omega


def beyondmimic_arrays(model, qpos: np.ndarray, framerate: float, fps: int = DEFAULT_BEYONDMIMIC_FPS) -> dict:
    """The beyondmimic-format arrays (see the module docstring) of qpos (T, 7 + DOF) at
    framerate, for the robot's MjModel (whose qpos layout qpos follows)."""
    if isinstance(fps, bool) or int(fps) != fps or fps <= 0:
        raise ValueError(f"beyondmimic fps must be a positive whole number, got {fps!r}")
    fps = int(fps)
    q = resample_qpos(qpos, framerate, fps)
    dt = 1.0 / fps
    positions, quaternions = body_poses(model, q)
    return dict(
        fps=np.array([fps], dtype=np.int64),
        joint_names=np.asarray(joint_info(model).names, dtype=str),
        body_names=np.asarray(body_names(model)[1:], dtype=str),
        joint_pos=q[:, 7:],
        joint_vel=linear_velocity(q[:, 7:], dt),
        body_pos_w=positions,
        body_quat_w=quaternions,
        body_lin_vel_w=linear_velocity(positions, dt),
        body_ang_vel_w=angular_velocity(quaternions, dt),
    )


def write_beyondmimic_npz(path, model, qpos: np.ndarray, framerate: float, fps: int = DEFAULT_BEYONDMIMIC_FPS) -> Path:
    """Write beyondmimic_arrays(model, qpos, framerate, fps) to path (atomically)."""
    return write_atomic_npz(path, **beyondmimic_arrays(model, qpos, framerate, fps))


def csv_text(qpos: np.ndarray, framerate: float, fps: float = DEFAULT_CSV_FPS) -> str:
    """The csv format of qpos (T, 7 + DOF) at framerate: rows [base xyz, base quaternion xyzw,
    joints] at fps, no header, each number written exactly (shortest round-trip repr)."""
    q = resample_qpos(qpos, framerate, fps)
    rows = np.concatenate([q[:, :3], q[:, [4, 5, 6, 3]], q[:, 7:]], axis=1)
    return "".join(",".join(map(repr, row)) + "\n" for row in rows.tolist())


def write_csv(path, qpos: np.ndarray, framerate: float, fps: float = DEFAULT_CSV_FPS) -> Path:
    """Write csv_text(qpos, framerate, fps) to path (atomically)."""
    return write_atomic_text(path, csv_text(qpos, framerate, fps))


def read_csv(path: str | os.PathLike) -> np.ndarray:
    """qpos rows (T, 7 + DOF), quaternion back in wxyz, of a csv-format file."""
    rows = np.loadtxt(path, delimiter=",", ndmin=2)
    if rows.shape[1] < 7 or len(rows) == 0:
        raise ValueError(f"{path}: expected rows of at least 7 numbers (base xyz, quaternion xyzw), got shape {rows.shape}")
    return np.concatenate([rows[:, :3], rows[:, [6, 3, 4, 5]], rows[:, 7:]], axis=1)


def write_outputs(
    path,
    formats,
    model,
    qpos: np.ndarray,
    framerate: float,
    *,
    beyondmimic_fps: int = DEFAULT_BEYONDMIMIC_FPS,
    csv_fps: float = DEFAULT_CSV_FPS,
    joint_names: Sequence[str] | None = None,
) -> dict[str, Path]:
    """Write qpos (T, 7 + DOF) at framerate in every selected format to output_paths(path,
    formats); model is the robot's MjModel (joint and body names, forward kinematics), None
    where no format needs it (the seed npz and the CSV, given joint_names); joint_names: its
    non-free joints' names (joint_info(model).names, found from the model where None)."""
    paths = output_paths(path, formats)
    if model is None and ("beyondmimic" in paths or ("seed" in paths and joint_names is None)):
        raise ValueError(f"writing {sorted(paths)} needs the robot model (the seed npz alone: its joint names)")
    writers = {
        "seed": lambda p: write_seed_npz(p, qpos, joint_info(model).names if joint_names is None else joint_names, framerate),
        "beyondmimic": lambda p: write_beyondmimic_npz(p, model, qpos, framerate, beyondmimic_fps),
        "csv": lambda p: write_csv(p, qpos, framerate, csv_fps),
    }
    return {f: writers[f](p) for f, p in paths.items()}


def write_scaled_object(directory, track, framerate: float, source_scale: float) -> tuple[Path, Path]:
    """Write a scene.objects.ObjectTrack as it was retargeted (robot-sized, grounded: a
    PreparedClip's motion.object_track) to directory/<name>.obj and <name>_poses.json (see
    the module docstring); source_scale: the source-to-robot scale, recorded in the JSON.
    Returns (mesh path, poses path); the poses are written last."""
    directory = Path(directory)
    mesh = track.mesh.copy()
    first = float(track.scales[0])
    mesh.vertices = np.asarray(track.mesh.vertices, dtype=np.float64) * first
    poses = {
        "object": track.name,
        "mesh": f"{track.name}.obj",
        "convention": "world = scale[t] * rotation[t] @ v + translation[t], v a vertex of the mesh",
        "framerate": float(framerate),
        "frames": track.num_frames,
        "source_to_robot_scale": float(source_scale),
        "translation": track.translations.tolist(),
        "rotation": track.rotations.tolist(),
        "scale": (track.scales / first).tolist(),
    }
    mesh_path = write_atomic_text(directory / f"{track.name}.obj", mesh.export(file_type="obj"))
    poses_path = write_atomic_text(directory / f"{track.name}_poses.json", json.dumps(poses, indent=1))
    return mesh_path, poses_path


def is_readable(path: Path, fmt: str) -> bool:
    """True when path reads back as a non-empty file of format fmt (every key of an npz)."""
    try:
        if fmt == "csv":
            return len(read_csv(path)) > 0
        keys = SEED_KEYS if fmt == "seed" else BEYONDMIMIC_KEYS
        with np.load(path) as data:
            return all(key in data.files for key in keys) and len(data["joint_pos"]) > 0
    except Exception:  # noqa: BLE001 - any unreadable file counts as incomplete
        return False
