"""The shipped climbing clips (../shared/data/mocap_climb seq_0 and seq_1, real motion capture
with their boxes), whole, and the demo clip, retargeted once per module with the shipped G1
profile and its hard constraints (skipped without ../shared/data):

- foot sliding (METHOD.md section 4: the robot toe moves more than 1 cm horizontally in a
  frame where the source toe moved at most 1 cm horizontally) is 0;
- no joint that moves no mapped point (robot.mapping.untracked_joints) spends more than 5% of
  the frames within 0.05 rad of a limit;
- no collision sphere ends more than 5 mm inside the boxes or the floor;
- the robot's ankle points stay within 10 cm of their targets in all but 2% of the frames (a
  swing foot caught at a box edge, then held there by the sticking through its stance, reads
  12-15 cm for 200 frames of seq_1 when the feet's pitch is free);
- the device quality figures (metrics/device.py) are the host Evaluator's report within
  quality_tolerances.py's tolerances on each clip's first 256 frames (the climbs onto the
  boxes), as solved and sunk 3 cm into the boxes and floor;
- where the source lifts a stance heel, the robot foot pitches about its toe rather than rising
  whole: few frames with both robot feet more than 3 cm above every surface while a source
  foot point is within 3 cm of one (scripts/bench.py floating_frames: 8 and 1 at the defaults;
  12 and 1 when sticking held a lifting heel, 12 and 4 then at topology_interval 4).
"""

from __future__ import annotations

import numpy as np
import pytest
from bench_script import bench
from conftest import shared_path
from quality_tolerances import TERRAIN_MESH_DEPTH, check, first_frames

from omniretarget_jax.data_sources import create_data_source
from omniretarget_jax.demo import demo_motion
from omniretarget_jax.metrics import evaluator_from_profile, foot_sliding
from omniretarget_jax.metrics.device import device_quality
from omniretarget_jax.metrics.evaluate import toe_point
from omniretarget_jax.post import sole_probe_positions
from omniretarget_jax.retargeter import from_profile
from omniretarget_jax.robot import load_robot_config
from omniretarget_jax.robot.mapping import untracked_joints
from omniretarget_jax.robot.collision import sphere_world_centers

CLIPS = ("seq_0", "seq_1")
NEAR_LIMIT = 0.05  # rad
NEAR_LIMIT_SHARE = 0.05
ANKLE_ERROR, ANKLE_ERROR_SHARE = 0.10, 0.02  # m, share of frames
FLOATING_FRAMES = {"seq_0": 10, "seq_1": 3}  # at most
DEVICE_FIGURES_FRAMES = 256  # 8.5 s: both clips' climbs onto their boxes


def g1(source=None, **options):
    """The shipped G1 profile's retargeter (its default: the hard constraints)."""
    return from_profile(load_robot_config(source=source), **options)


@pytest.fixture(scope="module")
def runs(g1_retargeter):
    """name -> (retargeter, result) of both climbing clips, whole, and the demo clip."""
    out = {}
    for seq in CLIPS:
        folder = shared_path("mocap_climb", seq)
        motion = create_data_source("joint_positions", folder / "joints_120fps.npy").load()
        retargeter = g1("mocap", source_target_names=motion.target_names, terrain_mesh_path=str(folder / "terrain.obj"))
        out[seq] = retargeter, retargeter.retarget(motion, enable_terrain_scaling=True)
    out["demo"] = g1_retargeter, g1_retargeter.retarget(demo_motion(duration=2.0))
    return out


def toes(retargeter, result):
    """(T, 2, 3) robot toes (metrics.evaluate.toe_point of each foot's sole probes) and the
    source's toe targets (the profile's height_estimation feet) of the prepared clip."""
    probes = {name: toe_point(local)[None] for name, _, local in retargeter.contact.probes}
    robot = sole_probe_positions(retargeter.model, result.qpos, probes)
    robot = np.stack([robot[name][:, 0] for name in retargeter.contact.feet], axis=1)
    motion = result.prepared.motion
    return robot, motion.positions[:, motion.indices_of(retargeter.height_estimation["feet"][:2])]


@pytest.mark.parametrize("clip", [*CLIPS, "demo"])
def test_no_foot_sliding(runs, clip):
    retargeter, result = runs[clip]
    sliding = foot_sliding(*toes(retargeter, result), result.framerate)
    worst = sliding.robot_speed[sliding.stance].max() / result.framerate
    print(f"{clip}: {len(result.qpos)} frames, stance {sliding.stance_frames}, sliding {sliding.duration:.4f}, largest stance toe step {worst * 1000:.2f} mm")
    assert sliding.stance_frames[0] > 50 and sliding.stance_frames[1] > 50
    assert sliding.duration == 0.0


@pytest.mark.parametrize("clip", CLIPS)
def test_untracked_joints_stay_off_their_limits(runs, clip):
    retargeter, result = runs[clip]
    names = untracked_joints(retargeter.model, retargeter.mapping)
    assert {"left_wrist_yaw_joint", "right_wrist_yaw_joint"} <= set(names)
    index = [retargeter.joints.names.index(name) for name in names]
    theta = result.qpos[:, 7:][:, index]
    near = (theta - retargeter.joints.lower[index] < NEAR_LIMIT) | (retargeter.joints.upper[index] - theta < NEAR_LIMIT)
    shares = dict(zip(names, near.mean(axis=0).round(3).tolist()))
    print(f"{clip}: share of frames within {NEAR_LIMIT} rad of a limit {shares}")
    assert near.mean(axis=0).max() <= NEAR_LIMIT_SHARE


@pytest.mark.parametrize("clip", CLIPS)
def test_no_sphere_deep_in_the_boxes(runs, clip):
    import mujoco

    retargeter, result = runs[clip]
    spheres = retargeter.contact.spheres
    data = mujoco.MjData(retargeter.model)
    centres = []
    for q in result.qpos:
        data.qpos[:] = q
        mujoco.mj_kinematics(retargeter.model, data)
        centres.append(sphere_world_centers(data, spheres))
    centres = np.asarray(centres)  # (T, S, 3)
    clearance = result.prepared.terrain.distance(centres.reshape(-1, 3))
    depth = -(clearance.reshape(centres.shape[:2]) - np.asarray(spheres.radii)).min()
    print(f"{clip}: deepest collision sphere {depth * 1000:.2f} mm")
    assert depth <= 0.005


@pytest.mark.parametrize("clip", CLIPS)
def test_ankles_follow_their_targets(runs, clip):
    import mujoco

    retargeter, result = runs[clip]
    mapping = retargeter.mapping
    index = [mapping.target_names.index(name) for name in ("LeftFoot", "RightFoot")]
    bodies = [mujoco.mj_name2id(retargeter.model, mujoco.mjtObj.mjOBJ_BODY, mapping.body_names[i]) for i in index]
    data = mujoco.MjData(retargeter.model)
    points = []
    for q in result.qpos:
        data.qpos[:] = q
        mujoco.mj_kinematics(retargeter.model, data)
        points.append(data.xpos[bodies] + np.einsum("kij,kj->ki", data.xmat[bodies].reshape(-1, 3, 3), mapping.offsets[index]))
    error = np.linalg.norm(np.asarray(points) - result.prepared.problem.targets[:, index], axis=-1)  # (T, 2)
    share = float((error > ANKLE_ERROR).any(axis=1).mean())
    print(f"{clip}: ankle error max {error.max() * 100:.1f} cm, over {ANKLE_ERROR * 100:.0f} cm in {share:.4f} of the frames")
    assert share <= ANKLE_ERROR_SHARE


@pytest.mark.parametrize("clip", CLIPS)
def test_a_lifting_heel_lets_the_foot_pitch_instead_of_float(runs, clip):
    from omniretarget_jax.metrics.evaluate import evaluator_from_profile

    retargeter, result = runs[clip]
    report = evaluator_from_profile(retargeter, load_robot_config(source="mocap")).evaluate(
        result, retargeter.solved_terrain(result.prepared)
    )
    source = bench.source_foot_distance(retargeter, result.prepared, ("LeftToeBase", "RightToeBase"))
    floating = bench.floating_frames(report.per_frame["foot_clearance_m"], source)
    print(f"{clip}: {floating} floating frames")
    assert floating <= FLOATING_FRAMES[clip]


@pytest.mark.parametrize("clip", CLIPS)
def test_device_figures_are_the_host_reports(runs, clip):
    retargeter, result = runs[clip]
    evaluator = evaluator_from_profile(retargeter, load_robot_config(source="mocap"))
    start = first_frames(result, DEVICE_FIGURES_FRAMES)  # the whole clip's figures program took 0.5 GB more
    check(device_quality(retargeter, evaluator), evaluator, start, retargeter.solved_terrain(result.prepared), clip, TERRAIN_MESH_DEPTH)
