"""A deterministic procedural human motion in SMPL-X body-joint order, for demos and tests.

The demo skeleton (body/demo_skeleton.py, 1.70 m) is posed per frame: the
pelvis and feet follow a choreography (stand, walk, turn, squat, reach, stand), the legs
reach the feet by analytic inverse kinematics (so planted feet stay exactly still), and the
rest of the body follows smooth joint-angle curves. The frame is +Z up, metres; the person
starts at the origin facing +X, with their left on +Y.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from omniretarget_jax.body.demo_skeleton import (
    PELVIS_HEIGHT,
    REST_OFFSETS,
    SHIN,
    STANDING_HEIGHT,
    THIGH,
    TOE_HEIGHT,
    forward_kinematics,
)
from omniretarget_jax.body.names import SMPLX_BODY_JOINTS
from omniretarget_jax.motion import MotionData
from omniretarget_jax.scene.objects import ObjectTrack, sample_object_points

CYCLE_DURATION = 10.0  # one pass of the choreography, seconds

# Choreography times within one cycle (seconds).
_WALK = (1.1, 3.5, 0.5)  # pelvis start, stop, speed ramp
_WALK_SPEED = 1.1  # m/s
_WALK_STEPS = (1.15, 1.6, 2.05, 2.5, 2.95, 3.4)  # lift-off times, L first, alternating
_WALK_SWING = 0.36
_WALK_LEAD = 0.2  # a step lands where the pelvis will be this long after touchdown
_TURN = (4.15, 5.65)  # pelvis yaw +90 degrees between these times
_TURN_STEPS = (4.15, 4.52, 4.89, 5.26)  # L first (turning left)
_TURN_SWING = 0.32
_SQUAT = (5.7, 7.7, 0.8)  # start, end, ramp
_REACH = (7.75, 9.45, 0.7)
_LEG_REACH = 0.997  # held feet: hip-ankle distance at most this fraction of the leg length
_LEG_CEILING = 0.9985  # never beyond this fraction (swing feet out of reach are pulled in)
_HEIGHT_WINDOW = 0.06  # seconds, half-width of the pelvis-height erosion and of its smoothing
_HEIGHT_GRID = 0.0005  # seconds between samples of the pelvis-height limit
_HEIGHT_MARGIN = 0.0015  # metres kept below the limit (its slope bound times the grid step)


def demo_motion(duration: float = 10.0, framerate: float = 30.0) -> MotionData:
    """A procedural clip of round(duration * framerate) frames, (T, 22, 3) SMPL-X body joints.

    One 10 s cycle: stand 1 s, walk 2.1 m forward (+X, up to 1.1 m/s) in six steps, turn left
    90 degrees in place in four steps, squat (pelvis down ~0.32 m, arms forward), reach
    overhead with the right arm, stand. Longer clips repeat the cycle from where the previous
    one ended; shorter ones are cut. Planted toes do not move at all; toes never go below 0.02.
    """
    if not np.isfinite(framerate) or framerate <= 0.0:
        raise ValueError(f"demo_motion: framerate must be finite and > 0, got {framerate}")
    num_frames = int(round(duration * framerate))
    if num_frames < 2:
        raise ValueError(f"demo_motion: needs at least 2 frames, got {num_frames}")
    times = np.arange(num_frames) / float(framerate)
    cycle = np.floor(times / CYCLE_DURATION + 1e-9).astype(np.int64)
    local_t = times - cycle * CYCLE_DURATION

    positions, root_rot, root_pos = _cycle_pose(local_t)

    # Each cycle starts where the previous ended: walked forward, turned 90 degrees left.
    end_xy = np.array([_walk_x(np.array([CYCLE_DURATION]))[0], 0.0])
    offsets = np.zeros((num_frames, 3))
    yaws = np.zeros(num_frames)
    xy, yaw = np.zeros(2), 0.0
    for c in range(int(cycle.max()) + 1):
        mask = cycle == c
        offsets[mask, :2] = xy
        yaws[mask] = yaw
        xy = xy + _rot2(yaw) @ end_xy
        yaw += np.pi / 2
    turn = _axis_rotation("z", yaws)
    positions = np.einsum("tij,tkj->tki", turn.as_matrix(), positions) + offsets[:, None, :]
    root_pos = turn.apply(root_pos) + offsets
    root_rot = turn * root_rot

    return MotionData(
        positions=positions,
        target_names=SMPLX_BODY_JOINTS,
        framerate=framerate,
        root_orientations=_wxyz(root_rot),
        root_translations=root_pos,
        human_height=STANDING_HEIGHT,
        metadata={"source": "demo"},
    )


def t_pose(num_frames: int = 30, framerate: float = 30.0) -> MotionData:
    """A still T-pose (num_frames, 22, 3): standing straight, arms out sideways, horizontal."""
    local = [Rotation.identity(num_frames) for _ in SMPLX_BODY_JOINTS]
    return _static_clip(local, num_frames, framerate, "t_pose")


def standing(num_frames: int = 30, framerate: float = 30.0) -> MotionData:
    """A still standing pose (num_frames, 22, 3): arms down at the sides, elbows a little bent."""
    zeros = np.zeros(num_frames)
    local = [Rotation.identity(num_frames) for _ in SMPLX_BODY_JOINTS]
    elbows = np.full(num_frames, 0.25)
    _set_arms(local, zeros, zeros, zeros, zeros, elbows, elbows)
    return _static_clip(local, num_frames, framerate, "standing")


# The carry pose: arms forward, elbows bent, wrists CARRY_HAND_GAP outside the box's sides.
_CARRY_ARMS = {"swing": 0.5, "raise": 0.0, "elbow": 1.2}  # radians, see _set_arms
CARRY_BOX_DEPTH = 0.32  # m, along the carrier's forward axis
CARRY_BOX_HEIGHT = 0.30
CARRY_HAND_GAP = 0.03  # m, wrist joint to the box side it holds
CARRY_MAX_DURATION = 5.6  # s: the choreography's squat starts at 5.7 s


def carry_box(duration: float = 4.0, framerate: float = 30.0, object_points: int = 40) -> MotionData:
    """A person carrying a box in front of the chest, (T, 22, 3) SMPL-X body joints plus the box.

    The legs, pelvis and heading follow demo_motion's choreography (stand 1 s, walk 2.1 m
    forward along +X, from 4.15 s the left turn); the arms hold a fixed carry pose in the
    thorax frame (Spine3), so the wrists keep their place on the box's sides. The box
    (CARRY_BOX_DEPTH x width x CARRY_BOX_HEIGHT m, the width such that each wrist joint is
    CARRY_HAND_GAP outside its side) is rigid in the thorax frame: R_t = the thorax's world
    rotation, p_t = thorax + R_t c with c the wrists' midpoint in that frame. Its mesh is
    centred on its own origin; object_points seeded surface samples ride with it.
    duration: at most CARRY_MAX_DURATION seconds.
    """
    if not np.isfinite(framerate) or framerate <= 0.0:
        raise ValueError(f"carry_box: framerate must be finite and > 0, got {framerate}")
    if not 0.0 < duration <= CARRY_MAX_DURATION:
        raise ValueError(f"carry_box: duration must be in (0, {CARRY_MAX_DURATION}] s, got {duration}")
    num_frames = int(round(duration * framerate))
    if num_frames < 2:
        raise ValueError(f"carry_box: {duration} s at {framerate} frames/s is fewer than 2 frames")
    t = np.arange(num_frames) / framerate
    joints = {name: i for i, name in enumerate(SMPLX_BODY_JOINTS)}
    plan = _plan(t)
    pelvis_pos = np.concatenate([plan["pelvis_xy"], _pelvis_height(t)[:, None]], axis=1)
    pelvis_rot = plan["pelvis_rot"]
    local = [Rotation.identity(num_frames) for _ in SMPLX_BODY_JOINTS]
    for side, prefix in ((1, "L"), (-1, "R")):
        hip, knee, ankle = _leg_ik(pelvis_pos, pelvis_rot, plan["left"] if side > 0 else plan["right"], side)
        local[joints[f"{prefix}_Hip"]] = hip
        local[joints[f"{prefix}_Knee"]] = knee
        local[joints[f"{prefix}_Ankle"]] = ankle
    for name in ("Spine1", "Spine2", "Spine3"):  # the thorax counter-rotates the pelvis twist
        local[joints[name]] = _axis_rotation("z", -0.5 * plan["twist"])
    arms = [np.full(num_frames, _CARRY_ARMS[key]) for key in ("swing", "swing", "raise", "raise", "elbow", "elbow")]
    _set_arms(local, *arms)
    positions = forward_kinematics(pelvis_pos, pelvis_rot, local)

    thorax_rot = pelvis_rot * local[joints["Spine1"]] * local[joints["Spine2"]] * local[joints["Spine3"]]
    thorax = positions[:, joints["Spine3"]]
    wrists = thorax_rot[:1].inv().apply(positions[0, [joints["L_Wrist"], joints["R_Wrist"]]] - thorax[0])
    width = float(wrists[0, 1] - wrists[1, 1]) - 2.0 * CARRY_HAND_GAP
    box = trimesh.creation.box(extents=(CARRY_BOX_DEPTH, width, CARRY_BOX_HEIGHT))
    rotations = thorax_rot.as_matrix()
    track = ObjectTrack(
        name="box",
        mesh=box,
        rotations=rotations,
        translations=thorax + np.einsum("tij,j->ti", rotations, wrists.mean(axis=0)),
        source="carry_box",
    )
    return MotionData(
        positions=positions,
        target_names=SMPLX_BODY_JOINTS,
        framerate=framerate,
        root_orientations=_wxyz(pelvis_rot),
        root_translations=pelvis_pos,
        human_height=STANDING_HEIGHT,
        metadata={"source": "demo", "pose": "carry_box", "box_extents": [CARRY_BOX_DEPTH, width, CARRY_BOX_HEIGHT]},
        object_points=track.to_world(sample_object_points(box, object_points, seed=0)),
        object_track=track,
    )


def _static_clip(local: list, num_frames: int, framerate: float, pose: str) -> MotionData:
    root_pos = np.tile([0.0, 0.0, PELVIS_HEIGHT], (num_frames, 1))
    root_rot = Rotation.identity(num_frames)
    positions = forward_kinematics(root_pos, root_rot, local)
    return MotionData(
        positions=positions,
        target_names=SMPLX_BODY_JOINTS,
        framerate=framerate,
        root_orientations=_wxyz(root_rot),
        root_translations=root_pos,
        human_height=STANDING_HEIGHT,
        metadata={"source": "demo", "pose": pose},
    )


# ----------------------------------------------------------------------------------------------
# The choreography of one cycle.


def _cycle_pose(t: np.ndarray) -> tuple[np.ndarray, Rotation, np.ndarray]:
    """Pose at cycle times t (T,): joint positions (T, 22, 3), pelvis rotations, pelvis (T, 3)."""
    n = t.size
    joints = {name: i for i, name in enumerate(SMPLX_BODY_JOINTS)}
    plan = _plan(t)
    pelvis_pos = np.concatenate([plan["pelvis_xy"], _pelvis_height(t)[:, None]], axis=1)
    pelvis_rot = plan["pelvis_rot"]

    local = [Rotation.identity(n) for _ in SMPLX_BODY_JOINTS]
    for side, prefix in ((1, "L"), (-1, "R")):
        foot = plan["left"] if side > 0 else plan["right"]
        hip, knee, ankle = _leg_ik(pelvis_pos, pelvis_rot, foot, side)
        local[joints[f"{prefix}_Hip"]] = hip
        local[joints[f"{prefix}_Knee"]] = knee
        local[joints[f"{prefix}_Ankle"]] = ankle

    # Spine: slight lean when walking, forward in the squat, forward and to the left in the reach;
    # the thorax counter-rotates against the pelvis twist.
    squat, reach, twist = plan["squat"], plan["reach"], plan["twist"]
    walking = _walk_speed(t) / _WALK_SPEED
    lean = np.deg2rad(1.0) * walking + np.deg2rad(7.0) * squat + np.deg2rad(4.0) * reach
    side_bend = np.deg2rad(4.0) * reach
    for name in ("Spine1", "Spine2", "Spine3"):
        angles = np.stack([-0.5 * twist, lean, -side_bend], axis=1)
        local[joints[name]] = Rotation.from_euler("ZYX", angles)
    torso_lean = plan["pelvis_pitch"] + 3.0 * lean
    local[joints["Neck"]] = _axis_rotation("y", -0.4 * torso_lean)
    local[joints["Head"]] = _axis_rotation("y", -0.3 * torso_lean)

    # Arms: swing opposite to the legs when walking, forward and horizontal in the squat, the
    # right arm overhead in the reach (swing angles are measured from hanging down, in the
    # thorax frame, so the torso lean is added to keep the world direction).
    stride = plan["stride"]
    forward = (np.deg2rad(90.0) + torso_lean) * squat
    swing_l = 0.5 * stride + forward
    swing_r = -0.5 * stride + forward + (np.deg2rad(160.0) + torso_lean) * reach
    raise_l = np.zeros(n)
    raise_r = np.deg2rad(10.0) * reach
    elbow_l = 0.25 - 0.15 * squat + 0.3 * np.clip(swing_l, 0.0, None) * (1.0 - squat)
    elbow_r = 0.25 - 0.15 * squat - 0.2 * reach
    elbow_r = elbow_r + 0.3 * np.clip(swing_r, 0.0, None) * (1.0 - squat - reach)
    _set_arms(local, swing_l, swing_r, raise_l, raise_r, elbow_l, elbow_r)

    return forward_kinematics(pelvis_pos, pelvis_rot, local), pelvis_rot, pelvis_pos


def _plan(t: np.ndarray) -> dict:
    """The choreography at cycle times t (T,), everything but the pelvis height.

    Keys: left, right (foot tracks, see _foot_tracks), pelvis_xy (T, 2),
    pelvis_rot, pelvis_pitch, twist, stride (T,), squat and reach weights (T,) in [0, 1],
    nominal_z (T,) the pelvis height the legs allow at most.
    """
    n = t.size
    # Heading frame: where the body is and which way it faces, without the gait's oscillations.
    heading_xy = np.stack([_walk_x(t), np.zeros(n)], axis=1)
    heading_yaw = _heading_yaw(t)
    fwd = np.stack([np.cos(heading_yaw), np.sin(heading_yaw)], axis=1)

    left, right = _foot_tracks(t)
    # How far each toe is ahead of the body, for pelvis twist and arm swing (zero when still).
    lead_l = np.sum((left[0][:, :2] - heading_xy) * fwd, axis=1)
    lead_r = np.sum((right[0][:, :2] - heading_xy) * fwd, axis=1)
    stride = lead_r - lead_l  # > 0 when the right foot is ahead

    squat = _window(t, *_SQUAT)
    reach = _window(t, *_REACH)
    twist = 0.15 * stride
    pelvis_pitch = np.deg2rad(20.0) * squat + np.deg2rad(3.0) * reach
    pelvis_angles = np.stack([heading_yaw + twist, pelvis_pitch, np.zeros(n)], axis=1)
    pelvis_rot = Rotation.from_euler("ZYX", pelvis_angles)
    return {
        "left": left,
        "right": right,
        "pelvis_xy": heading_xy - (0.10 * squat)[:, None] * fwd,  # hips go back in the squat
        "pelvis_rot": pelvis_rot,
        "pelvis_pitch": pelvis_pitch,
        "twist": twist,
        "stride": stride,
        "squat": squat,
        "reach": reach,
        "nominal_z": PELVIS_HEIGHT - 0.32 * squat,
    }


def _pelvis_height(t: np.ndarray) -> np.ndarray:
    """Pelvis z (T,): smooth, and never above what lets every planted foot be reached.

    The hard limit (_height_limit, less a margin) is sampled on a fixed fine time grid, eroded
    (minimum over a window) and averaged over a window, then interpolated to t. The margin
    covers what the limit can do between grid points, so planted feet are reached exactly.
    """
    step, half = _HEIGHT_GRID, int(round(_HEIGHT_WINDOW / _HEIGHT_GRID))
    first = int(np.floor(t.min() / step)) - 2 * half - 2
    last = int(np.ceil(t.max() / step)) + 2 * half + 2
    grid = np.arange(first, last + 1) * step
    limit = _height_limit(grid) - _HEIGHT_MARGIN
    eroded = np.lib.stride_tricks.sliding_window_view(limit, 2 * half + 3).min(axis=-1)
    weights = 1.0 + np.cos(np.pi * np.arange(-half, half + 1) / (half + 1))
    smooth = np.convolve(eroded, weights / weights.sum(), mode="valid")
    return np.interp(t, grid[2 * half + 1 : -2 * half - 1], smooth)


def _height_limit(t: np.ndarray) -> np.ndarray:
    """Highest pelvis z (T,) at which each held foot (see _swing_shaping) is still reached."""
    plan = _plan(t)
    limit = plan["nominal_z"]
    pelvis_at_zero = np.concatenate([plan["pelvis_xy"], np.zeros((t.size, 1))], axis=1)
    reach = _LEG_REACH * (THIGH + SHIN)
    for side in (1, -1):
        foot = plan["left"] if side > 0 else plan["right"]
        held = _swing_shaping(foot[3])[0] == 0.0
        ankle, _ = _foot_frame(foot)
        hip = _hip_position(pelvis_at_zero, plan["pelvis_rot"], side)
        horizontal = np.linalg.norm(ankle[:, :2] - hip[:, :2], axis=1)
        if (horizontal[held] >= reach).any():
            raise AssertionError("demo choreography places a held foot out of the leg's reach")
        height = ankle[:, 2] - hip[:, 2] + np.sqrt(np.clip(reach**2 - horizontal**2, 0.0, None))
        limit = np.where(held, np.minimum(limit, height), limit)
    return limit


def _set_arms(local, swing_l, swing_r, raise_l, raise_r, elbow_l, elbow_r) -> None:
    """Shoulder and elbow rotations (all angles (T,) radians) written into local.

    Arms hang down 10 degrees out from the body, minus raise (sideways), then swing forward
    about the lateral axis by swing; elbows bend the forearm forward by elbow.
    """
    joints = {name: i for i, name in enumerate(SMPLX_BODY_JOINTS)}
    hang = np.deg2rad(80.0)
    arms = ((1, swing_l, raise_l, elbow_l, "L"), (-1, swing_r, raise_r, elbow_r, "R"))
    for side, swing, lift, elbow, prefix in arms:
        down = _axis_rotation("x", -side * (hang - lift))
        local[joints[f"{prefix}_Shoulder"]] = _axis_rotation("y", -swing) * down
        local[joints[f"{prefix}_Elbow"]] = _axis_rotation("z", -side * np.clip(elbow, 0.0, None))


def _walk_x(t: np.ndarray) -> np.ndarray:
    """Forward distance (T,) walked by time t: speed ramps up and down smoothly."""
    start, stop, ramp = _WALK
    speeding = _ramp_integral(t, start, start + ramp)
    return _WALK_SPEED * (speeding - _ramp_integral(t, stop - ramp, stop))


def _walk_speed(t: np.ndarray) -> np.ndarray:
    """Forward speed (T,), the time derivative of _walk_x."""
    start, stop, ramp = _WALK
    return _WALK_SPEED * (_smoothstep((t - start) / ramp) - _smoothstep((t - stop + ramp) / ramp))


def _heading_yaw(t: np.ndarray) -> np.ndarray:
    """Facing direction (T,) in radians: 0 (+X), then turning left by 90 degrees."""
    return 0.5 * np.pi * _smoothstep((t - _TURN[0]) / (_TURN[1] - _TURN[0]))


def _heading_at(time: float) -> tuple[np.ndarray, float]:
    """Heading position (2,) and yaw at one cycle time."""
    t = np.array([time])
    return np.array([_walk_x(t)[0], 0.0]), float(_heading_yaw(t)[0])


def _stance_toe(time: float, side: int) -> tuple[np.ndarray, float]:
    """Where a foot (side +1 left, -1 right) stands when the body is at its heading at time."""
    xy, yaw = _heading_at(time)
    return xy + _rot2(yaw) @ np.array([REST_OFFSETS[10][0], side * REST_OFFSETS[1][1]]), yaw


def _foot_tracks(t: np.ndarray):
    """Left and right foot tracks at times t (T,): (toe (T, 3), yaw (T,), pitch (T,), phase (T,)).

    phase is the swing phase in [0, 1) during a step, -1 while planted. Feet stay planted
    between steps; before a step the heel rises about the toe; during a step the toe lifts
    first, moves to the next foothold while the heel comes down, and lands flat.
    """
    steps = []  # (side, lift, land, heel raise angle, heel raise time, foothold time)
    for k, lift in enumerate(_WALK_STEPS):
        land = lift + _WALK_SWING
        hold = min(land + _WALK_LEAD, _WALK[1])
        steps.append((1 if k % 2 == 0 else -1, lift, land, np.deg2rad(35.0), 0.25, hold))
    for k, lift in enumerate(_TURN_STEPS):
        land = lift + _TURN_SWING
        # The last step of each foot lands in the final stance.
        hold = _TURN[1] if k >= len(_TURN_STEPS) - 2 else min(land + 0.25, _TURN[1])
        steps.append((1 if k % 2 == 0 else -1, lift, land, np.deg2rad(8.0), 0.1, hold))

    tracks = []
    for side in (1, -1):
        toe_xy0, yaw0 = _stance_toe(0.0, side)
        toe = np.tile([toe_xy0[0], toe_xy0[1], TOE_HEIGHT], (t.size, 1))
        yaw = np.full(t.size, yaw0)
        pitch = np.zeros(t.size)
        phase = np.full(t.size, -1.0)
        for step_side, lift, land, heel, heel_time, hold_time in steps:
            if step_side != side:
                continue
            toe_xy1, yaw1 = _stance_toe(hold_time, side)
            rising = (t >= lift - heel_time) & (t < lift)
            pitch[rising] = heel * _smoothstep((t[rising] - (lift - heel_time)) / heel_time)
            swing = (t >= lift) & (t < land)
            s = (t[swing] - lift) / (land - lift)
            move = _smoothstep((s - 0.15) / 0.7)  # the toe lifts before it moves, lands after
            toe[swing, :2] = toe_xy0 + move[:, None] * (toe_xy1 - toe_xy0)
            toe[swing, 2] = TOE_HEIGHT + 0.04 * (1.0 - np.cos(2.0 * np.pi * s))  # up to 0.08
            yaw[swing] = yaw0 + move * (yaw1 - yaw0)
            toe_up = np.sin(np.pi * np.clip((s - 0.3) / 0.7, 0.0, 1.0)) ** 2
            pitch[swing] = heel * (1.0 - _smoothstep((s - 0.1) / 0.45)) - np.deg2rad(10.0) * toe_up
            phase[swing] = s
            after = t >= land
            toe[after] = [toe_xy1[0], toe_xy1[1], TOE_HEIGHT]
            yaw[after] = yaw1
            pitch[after] = 0.0
            phase[after] = -1.0
            toe_xy0, yaw0 = toe_xy1, yaw1
        tracks.append((toe, yaw, pitch, phase))
    return tracks


def _swing_shaping(phase: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weight (T,) in [0, 1] with which a swinging leg is shortened, and its length cap (T,).

    The weight is 0 while the foot is held: planted (phase -1) or its toe near the ground
    (phase < 0.15 or > 0.85). The cap bends the knee to ~60 degrees early in the swing and
    lets the leg stretch out again before the foot lands.
    """
    s = np.where(phase < 0.0, 0.0, phase)
    weight = _smoothstep((s - 0.15) / 0.3) * (1.0 - _smoothstep((s - 0.6) / 0.25))
    bump = np.sin(np.pi * np.clip((s - 0.15) / 0.55, 0.0, 1.0)) ** 2
    cap = (_LEG_REACH - 0.15 * bump) * (THIGH + SHIN)
    return weight, cap


def _foot_frame(foot) -> tuple[np.ndarray, Rotation]:
    """Ankle position (T, 3) and foot world rotation from a foot track (toe, yaw, pitch, phase)."""
    toe, yaw, pitch, _ = foot
    rot = Rotation.from_euler("ZY", np.stack([yaw, pitch], axis=1))
    return toe - rot.apply(np.array(REST_OFFSETS[10])), rot


def _hip_position(pelvis_pos: np.ndarray, pelvis_rot: Rotation, side: int) -> np.ndarray:
    return pelvis_pos + pelvis_rot.apply(np.array(REST_OFFSETS[1 if side > 0 else 2]))


def _leg_ik(pelvis_pos, pelvis_rot, foot, side) -> tuple[Rotation, Rotation, Rotation]:
    """Hip, knee and ankle local rotations putting the foot on its track (exactly when held).

    Hip = Rz(yaw) Rx(roll) Ry(pitch), knee = Ry(flexion >= 0), ankle = whatever remains of the
    foot's rotation relative to the pelvis.
    """
    ankle, foot_rot = _foot_frame(foot)
    relative = pelvis_rot.inv() * foot_rot
    d = pelvis_rot.inv().apply(ankle - _hip_position(pelvis_pos, pelvis_rot, side))
    # A swinging leg is shortened smoothly toward its cap (held feet are reached exactly).
    dist = np.linalg.norm(d, axis=1)
    weight, cap = _swing_shaping(foot[3])
    shaped = dist - weight * (dist - _softmin2(dist, cap, 0.01))
    shaped = np.minimum(shaped, _LEG_CEILING * (THIGH + SHIN))
    d *= (shaped / np.maximum(dist, 1e-12))[:, None]
    forward = relative.apply([1.0, 0.0, 0.0])
    hip_yaw = np.arctan2(forward[:, 1], forward[:, 0])
    d = _axis_rotation("z", -hip_yaw).apply(d)
    roll = np.arctan2(d[:, 1], -d[:, 2])
    vx, vz = d[:, 0], -np.hypot(d[:, 1], d[:, 2])
    dist2 = vx**2 + vz**2
    cos_knee = np.clip((dist2 - THIGH**2 - SHIN**2) / (2.0 * THIGH * SHIN), -1.0, 1.0)
    knee = np.arccos(cos_knee)
    pitch = np.arctan2(-vx, -vz) - np.arctan2(SHIN * np.sin(knee), THIGH + SHIN * np.cos(knee))
    hip = Rotation.from_euler("ZXY", np.stack([hip_yaw, roll, pitch], axis=1))
    knee_rot = _axis_rotation("y", knee)
    ankle_rot = (hip * knee_rot).inv() * relative
    return hip, knee_rot, ankle_rot


# ----------------------------------------------------------------------------------------------
# Small smooth helpers.


def _smoothstep(u: np.ndarray) -> np.ndarray:
    """3u^2 - 2u^3 on [0, 1], 0 before, 1 after."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def _ramp_integral(t: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """Integral from -inf to t of smoothstep((s - t0) / (t1 - t0)) ds."""
    width = t1 - t0
    u = np.clip((t - t0) / width, 0.0, 1.0)
    return width * (u**3 - 0.5 * u**4) + np.maximum(t - t1, 0.0)


def _window(t: np.ndarray, start: float, end: float, ramp: float) -> np.ndarray:
    """Smooth 0 -> 1 -> 0 window (T,): up over [start, start+ramp], down over [end-ramp, end]."""
    return _smoothstep((t - start) / ramp) * (1.0 - _smoothstep((t - (end - ramp)) / ramp))


def _softmin2(a: np.ndarray, b: np.ndarray, width: float) -> np.ndarray:
    """Smooth minimum of two arrays, never above the true minimum."""
    return np.minimum(a, b) - width * np.log1p(np.exp(-np.abs(a - b) / width))


def _axis_rotation(axis: str, angles: np.ndarray) -> Rotation:
    """Rotations about one axis ("x", "y" or "z") by angles (T,) radians."""
    return Rotation.from_euler(axis, np.asarray(angles, dtype=np.float64).reshape(-1, 1))


def _rot2(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s], [s, c]])


def _wxyz(rot: Rotation) -> np.ndarray:
    """Quaternions (T, 4) wxyz of a rotation stack."""
    xyzw = rot.as_quat()
    return np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1)


def on_terrain(motion: MotionData, mesh, stance_speed: float = 0.3) -> MotionData:
    """A flat-ground clip in SMPL-X order (demo_motion, standing) walked over a terrain mesh
    (scene.generate): each foot rests on the terrain's top under it, the body follows.

    Per foot (toe L_Foot / R_Foot, ankle L_Ankle / R_Ankle): stance frames are those where the
    toe moves slower than stance_speed (m/s); on a stance run the foot is raised by h, the
    highest terrain top under its toe and ankle during the run; between runs h goes to the next
    run's value over the first third of the swing (smoothstep), so that the swing foot clears a
    riser. Toe and ankle z += h_foot, knee z += (h_foot + h_body) / 2, every other joint (and the
    root translation) z += h_body = (h_left + h_right) / 2.
    """
    from .scene.generate import height

    positions = motion.positions.copy()
    num_frames = motion.num_frames
    index = {name: i for i, name in enumerate(motion.target_names)}
    lifts = {}
    for side in "LR":
        toe, ankle = positions[:, index[f"{side}_Foot"]], positions[:, index[f"{side}_Ankle"]]
        speed = np.r_[0.0, np.linalg.norm(np.diff(toe, axis=0), axis=-1) * motion.framerate]
        top = np.maximum(height(mesh, toe[:, :2]), height(mesh, ankle[:, :2]))
        stance = np.r_[speed < stance_speed, False]
        starts = np.flatnonzero(stance[1:] & ~stance[:-1]) + 1
        starts = np.r_[0, starts] if stance[0] else starts
        stops = np.flatnonzero(stance[:-1] & ~stance[1:]) + 1
        runs = list(zip(starts, stops))
        lift = np.full(num_frames, top.max() if not runs else 0.0)
        levels = [top[a:b].max() for a, b in runs]
        for (a, b), level in zip(runs, levels):
            lift[a:b] = level
        if runs:
            lift[: runs[0][0]] = levels[0]
            lift[runs[-1][1] :] = levels[-1]
        for (_, b), (a, _), before, after in zip(runs[:-1], runs[1:], levels[:-1], levels[1:]):
            s = (np.arange(b, a) - b + 1) / (a - b + 1)
            lift[b:a] = before + (after - before) * _smoothstep(np.minimum(1.0, 3.0 * s))
        lifts[side] = lift
    body = 0.5 * (lifts["L"] + lifts["R"])
    raised = np.repeat(body[:, None], motion.num_targets, axis=1)
    for side in "LR":
        raised[:, index[f"{side}_Foot"]] = raised[:, index[f"{side}_Ankle"]] = lifts[side]
        raised[:, index[f"{side}_Knee"]] = 0.5 * (lifts[side] + body)
    positions[..., 2] += raised
    translations = None
    if motion.root_translations is not None:
        translations = motion.root_translations.copy()
        translations[:, 2] += body
    return dataclasses.replace(motion, positions=positions, root_translations=translations)
