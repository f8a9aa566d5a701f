"""Foot stabilisation after the solve ("xyz_nudge", the OmniRetarget reference code's post-process), on the host.

Only the base translation moves (qpos[:, :3]); the base orientation and the joints are kept.
With k = smoothing_window // 2 and M = max_correction:

1. lift: per frame the smallest upward shift r_t >= 0 that gives every sole probe a signed
   distance >= clearance to the terrain (exact for flat ground; a few fixed-point steps on an SDF
   grid), clipped to M, then smoothed as s = mean_k(max_k(r)) (moving max, then moving mean,
   both over 2k + 1 frames with indices clamped at the clip's ends). Every window of the mean
   holds frame t's moving max, so s_t >= min(r_t, M): the smoothing never gives up clearance.
2. stance: after the lift, a foot is in stance on frames where its lowest probe is within
   contact_clearance of the terrain and its mean probe height moves at most vertical_speed
   (m/s), in runs of at least min_stance_frames frames.
3. anchor: on a stance run the base is shifted in x, y by (foot x, y at the run's first frame -
   foot x, y now); with both feet in stance the two shifts are averaged. The shift is clipped to
   norm M and smoothed by a moving mean over 2k + 1 frames.
Bounds: lift in [0, M], |xy shift| <= M; from one frame to the next the lift changes by at most
M / (2k + 1) and the xy shift by at most 2 M / (2k + 1).
"""

from __future__ import annotations

from typing import Any, Mapping

import mujoco
import numpy as np

from .scene.terrain import Terrain
from .settings import FootStabilization


def sole_probe_positions(
    model: mujoco.MjModel, qpos: np.ndarray, probes: Mapping[str, np.ndarray]
) -> dict[str, np.ndarray]:
    """World positions name -> (T, P, 3) of body-frame probes name -> (P, 3) (robot.collision.
    foot_sole_probes) over a trajectory qpos (T, nq), by mujoco.mj_kinematics."""
    qpos = np.atleast_2d(np.asarray(qpos, dtype=np.float64))
    data = mujoco.MjData(model)
    ids = {}
    for name in probes:
        body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
        if body < 0:
            raise ValueError(f"foot body {name!r} is not in the model")
        ids[name] = body
    out = {name: np.empty((len(qpos), len(p), 3)) for name, p in probes.items()}
    for t, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        for name, local in probes.items():
            body = ids[name]
            out[name][t] = data.xpos[body] + np.asarray(local) @ data.xmat[body].reshape(3, 3).T
    return out


def _window_indices(num_frames: int, half: int) -> np.ndarray:
    """(T, 2 half + 1) frame indices of each frame's window, clamped to the clip."""
    offsets = np.arange(-half, half + 1)
    return np.clip(np.arange(num_frames)[:, None] + offsets[None, :], 0, num_frames - 1)


def _stance_runs(flags: np.ndarray, min_frames: int) -> list[tuple[int, int]]:
    """(start, stop) frame ranges (stop exclusive) of runs of True at least min_frames long."""
    runs, start = [], None
    for t, flag in enumerate(np.append(flags, False)):
        if flag and start is None:
            start = t
        elif not flag and start is not None:
            if t - start >= min_frames:
                runs.append((start, t))
            start = None
    return runs


def xyz_nudge(
    qpos: np.ndarray,
    sole_positions: Mapping[str, np.ndarray],
    terrain: Terrain | None,
    settings: FootStabilization,
    framerate: float,
) -> tuple[np.ndarray, dict[str, Any]]:
    """Move the base translation so that the feet clear the terrain and stance feet stay put.

    qpos: (T, 7 + DOF); sole_positions: foot name -> (T, P, 3) world probe positions for qpos
    (sole_probe_positions); terrain: its grid distances are used (None: flat ground); framerate: frames per second.
    Returns (new qpos (T, 7 + DOF), info) with info["correction"] (T, 3) the base shift,
    info["lift_required"] (T,), and info["stance"] foot name -> (T,) bool.
    """
    qpos = np.asarray(qpos, dtype=np.float64)
    num_frames = qpos.shape[0]
    correction = np.zeros((num_frames, 3))
    info: dict[str, Any] = {"correction": correction, "lift_required": np.zeros(num_frames)}
    info["stance"] = {name: np.zeros(num_frames, dtype=bool) for name in sole_positions}
    if not settings.enabled or num_frames == 0 or not sole_positions:
        return qpos.copy(), info
    for name, pos in sole_positions.items():
        if np.shape(pos)[0] != num_frames or np.shape(pos)[-1] != 3:
            raise ValueError(
                f"sole positions of {name!r} must have shape ({num_frames}, P, 3), "
                f"got {np.shape(pos)}"
            )
    terrain = Terrain.flat() if terrain is None else terrain
    probes = np.concatenate([np.asarray(p, dtype=np.float64) for p in sole_positions.values()], 1)
    half = max(0, int(settings.smoothing_window) // 2)
    window = _window_indices(num_frames, half)
    limit = float(settings.max_correction)

    # 1. lift
    lift = np.zeros(num_frames)
    for _ in range(max(1, settings.lift_iterations)):
        shifted = probes + np.stack([np.zeros_like(lift), np.zeros_like(lift), lift], -1)[:, None]
        deficit = settings.clearance - terrain.grid_distance(shifted).min(axis=1)
        if terrain.is_flat:
            lift = np.maximum(lift + deficit, 0.0)
            break
        if np.all(deficit <= 1e-7):
            break
        lift = lift + np.maximum(deficit, 0.0)
    info["lift_required"] = lift.copy()
    lift = np.minimum(lift, limit)
    lift = lift[window].max(axis=1)[window].mean(axis=1)
    correction[:, 2] = lift

    # 2. stance, 3. anchor
    shift_sum = np.zeros((num_frames, 2))
    shift_count = np.zeros(num_frames)
    for name, pos in sole_positions.items():
        pos = np.asarray(pos, dtype=np.float64).copy()
        pos[..., 2] += lift[:, None]
        clearance = terrain.grid_distance(pos).min(axis=1)
        height = pos[..., 2].mean(axis=1)
        speed = np.abs(np.gradient(height) * framerate) if num_frames > 1 else np.zeros(1)
        flags = (clearance <= settings.contact_clearance) & (speed <= settings.vertical_speed)
        foot_xy = pos[..., :2].mean(axis=1)
        stance = np.zeros(num_frames, dtype=bool)
        for start, stop in _stance_runs(flags, settings.min_stance_frames):
            stance[start:stop] = True
            shift_sum[start:stop] += foot_xy[start] - foot_xy[start:stop]
            shift_count[start:stop] += 1
        info["stance"][name] = stance
    shift = shift_sum / np.maximum(shift_count, 1)[:, None]
    norm = np.linalg.norm(shift, axis=1, keepdims=True)
    shift = shift * np.minimum(1.0, limit / np.maximum(norm, 1e-12))
    correction[:, :2] = shift[window].mean(axis=1)

    out = qpos.copy()
    out[:, :3] += correction
    return out, info
