"""Grounding at the robot's sole height: the heights of the mapped points on the feet above
their soles (robot.contact.foot_keypoint_heights), the prepared clip's lowest foot target at
that height on flat ground, on a terrain and with an object (prepare.py), and the G1 solved
with the hard constraints standing on its soles, its base where the unconstrained solve has it.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest
from humanoid_urdf import write_humanoid_urdf
from robot_tracking import DEMO_SECONDS, ROBOT_MODELS, STILL_FRAMES, clip_errors, retargeter

from omniretarget_jax.body.names import SMPLX_BODY_JOINTS
from omniretarget_jax.demo import carry_box, demo_motion, on_terrain, t_pose
from omniretarget_jax.motion import resample, scale
from omniretarget_jax.post import sole_probe_positions
from omniretarget_jax.retargeter import from_profile
from omniretarget_jax.robot import load_robot_config, load_robot_model, with_retargeting
from omniretarget_jax.robot.collision import default_pose_data
from omniretarget_jax.robot.contact import build_contact_model, foot_keypoint_heights
from omniretarget_jax.robot.kinematics import make_keypoint_model, positions
from omniretarget_jax.robot.mapping import build_mapping
from omniretarget_jax.scene import Terrain, generate

G1 = str(ROBOT_MODELS / "unitree_g1" / "unitree_g1.json")


@pytest.fixture(scope="module")
def humanoid(tmp_path_factory):
    model = load_robot_model(write_humanoid_urdf(tmp_path_factory.mktemp("humanoid")))
    return model, build_contact_model(model)


def test_humanoid_heights_above_the_sole(humanoid):
    """The test humanoid's foot frame sits at its ankle, 5 cm above its sole (humanoid_urdf.py)."""
    model, contact = humanoid
    assert contact.feet == ("left_foot", "right_foot")
    joints = {"Pelvis": "pelvis", "L_Ankle": "left_foot", "R_Ankle": "right_foot"}
    mapping = build_mapping(joints, SMPLX_BODY_JOINTS, model, {"left_foot": [0.1, 0.0, -0.02]})
    heights = foot_keypoint_heights(model, mapping, contact)
    assert heights == pytest.approx({"L_Ankle": 0.03, "R_Ankle": 0.05}, abs=1e-6)  # the pelvis is on no foot

    # standing on its spheres, which bulge below the flat sole, with 2 mm of clearance
    on_spheres = foot_keypoint_heights(model, mapping, contact, sphere_clearance=0.002)
    lift = on_spheres["L_Ankle"] - heights["L_Ankle"]
    assert on_spheres["R_Ankle"] - heights["R_Ankle"] == pytest.approx(lift)
    assert 0.002 < lift <= 0.002 + 0.02 + 1e-6  # bulge at most a quarter of the 8 cm middle extent

    one_foot = build_mapping({"L_Ankle": "left_foot"}, SMPLX_BODY_JOINTS, model)
    with pytest.raises(ValueError, match="right_foot"):
        foot_keypoint_heights(model, one_foot, contact)


def test_g1_ankle_heights_above_the_soles():
    """G1: its feet (the ankle roll links) carry the ankle points; their heights, recomputed from
    the keypoint kinematics and the sole probes at the default pose, are those of an ankle."""
    rt = retargeter(G1)
    model, contact = rt.model, rt.contact
    heights = foot_keypoint_heights(model, rt.mapping, contact)
    assert set(heights) == {"L_Ankle", "R_Ankle"}
    q = default_pose_data(model).qpos.copy()
    keypoints = make_keypoint_model(model, list(rt.mapping.body_names), rt.mapping.offsets)
    points = np.asarray(positions(keypoints, jnp.asarray(q)))
    soles = sole_probe_positions(model, q, {name: local for name, _, local in contact.probes})
    for target, foot in zip(("L_Ankle", "R_Ankle"), contact.feet):
        expected = points[rt.mapping.target_names.index(target), 2] - soles[foot][0, :, 2].min()
        assert heights[target] == pytest.approx(expected, abs=1e-5)
        assert 0.03 < heights[target] < 0.10
    assert heights["L_Ankle"] == pytest.approx(heights["R_Ankle"], abs=1e-4)
    # the G1's lowest spheres are its four sole spheres: standing on them adds only the clearance
    on_spheres = foot_keypoint_heights(model, rt.mapping, contact, sphere_clearance=0.002)
    assert on_spheres["L_Ankle"] - heights["L_Ankle"] == pytest.approx(0.002, abs=1e-6)


def foot_clearance(prepared, heights, distance=None) -> np.ndarray:
    """(T, F) height above the ground (or the terrain distance) of the sole point h_f under
    each foot target."""
    motion = prepared.motion
    soles = motion.positions[:, motion.indices_of(list(heights))] - np.outer(list(heights.values()), [0, 0, 1])
    return soles[..., 2] if distance is None else distance(soles.reshape(-1, 3)).reshape(soles.shape[:2])


def test_prepared_lowest_foot_target_at_its_height():
    rt = retargeter(G1)
    heights = rt.foot_keypoint_heights
    motion = demo_motion(duration=3.0)
    prepared = rt.prepare(motion)
    assert foot_clearance(prepared, heights).min() == pytest.approx(0.0, abs=1e-9)
    scaled = scale(resample(motion, rt.settings.preparation.framerate), prepared.scale)
    shifted = scaled.positions[..., 2] - prepared.ground_offset
    np.testing.assert_allclose(prepared.motion.positions[..., 2], shifted)

    # on a terrain scaled with the motion: the lowest sole point on it (its signed distance 0);
    # the step is deep, so the clip walks onto it and ends there, standing
    step = generate.step(height=0.2, depth=3.0, width=2.0, start=0.5)
    preparer = dataclasses.replace(rt.setup(enable_terrain_scaling=True), terrain=Terrain(step))
    on_step = preparer(on_terrain(motion, step))
    distance = on_step.terrain.distance
    clearance = foot_clearance(on_step, heights, distance)
    assert clearance.min() == pytest.approx(0.0, abs=1e-6)
    assert clearance[-1].min() == pytest.approx(0.0, abs=2e-3)
    assert foot_clearance(on_step, heights)[-1].min() > 0.1  # its top is 0.2 m scaled by ~0.78

    # an object is shifted with the body
    box = carry_box(duration=1.0, object_points=12)
    carried = rt.prepare(box)
    assert foot_clearance(carried, heights).min() == pytest.approx(0.0, abs=1e-9)
    scaled = scale(resample(box, rt.settings.preparation.framerate), carried.scale)
    offset = carried.ground_offset
    np.testing.assert_allclose(carried.motion.object_points[..., 2], scaled.object_points[..., 2] - offset)
    translations = scaled.object_track.translations[:, 2] - offset
    np.testing.assert_allclose(carried.motion.object_track.translations[:, 2], translations)


@pytest.fixture(scope="module")
def unconstrained():
    """The G1 profile's retargeter with penetration_resolver "none"."""
    profile = load_robot_config(G1)
    assert profile.retargeting.solve.penetration_resolver == "hard_constraint"  # the default
    return from_profile(with_retargeting(profile, penetration_resolver="none"))


# clip -> bound (m) on the largest lift of the base over the unconstrained solve's
MAX_LIFT = {"t_pose": 0.01, "demo": 0.015}


@pytest.mark.parametrize("clip", ["t_pose", "demo"])
def test_g1_stands_on_its_soles(clip, unconstrained):
    """Solved with the hard constraints, the G1's lowest sole probe is within a few mm of the
    floor on every frame (its sole spheres keep 2 mm of clearance; measured 2.0 mm on the
    T-pose, 1.7 to 2.6 mm on the demo), and its base is little above the unconstrained solve's:
    T-pose 3.6 mm; demo mean 6.4 to 7.0 mm, at most 8.5 to 10.0 mm (with the Delaunay options
    of the moment). With the source's toes grounded at z = 0 instead, the T-pose's base was
    17.2 mm higher (its ankle targets lay 1.3 cm below the standing robot's ankle points); the
    demo's, mean 7.9 and at most 13.1 mm, where the unconstrained feet sank too."""
    result, _ = clip_errors(G1, clip)
    rt = retargeter(G1)
    soles = sole_probe_positions(rt.model, result.qpos, {name: local for name, _, local in rt.contact.probes})
    lowest = np.concatenate([points[..., 2] for points in soles.values()], axis=1).min(axis=1)  # (T,)
    motion = demo_motion(duration=DEMO_SECONDS) if clip == "demo" else t_pose(num_frames=STILL_FRAMES)
    lift = result.qpos[:, 2] - unconstrained.retarget(motion).qpos[:, 2]
    print(
        f"{clip}: lowest sole probe {lowest.min() * 1000:.1f} to {lowest.max() * 1000:.1f} mm, median "
        f"{np.median(lowest) * 1000:.1f} mm; base lift over none: mean {lift.mean() * 1000:.1f} mm, "
        f"max {lift.max() * 1000:.1f} mm"
    )
    assert lowest.min() > -0.001 and lowest.max() < 0.005
    assert lift.mean() < 0.01 and lift.max() < MAX_LIFT[clip]
