"""make-profile: generated profiles track the demo clip about as well as the hand-written ones
on every shipped robot, the G1 URDF works end to end, and non-humanoids are refused.

"As well": the generated profile's mean demo-clip tracking error is at most 1.2 x the
hand-written profile's (both measured here, with demo_motion(duration=3.0)).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from humanoid_urdf import write_humanoid_urdf
from robot_tracking import clip_errors, shipped_profiles, tracking_errors

from omniretarget_jax.body.names import SMPLX_BODY_JOINTS
from omniretarget_jax.cli import main
from omniretarget_jax.demo import demo_motion, t_pose
from omniretarget_jax.retargeter import from_profile
from omniretarget_jax.robot import load_robot_config
from omniretarget_jax.robot.make_profile import NotHumanoidError, make_profile, write_profile

TOLERANCE = 1.2


@pytest.mark.parametrize("path", shipped_profiles(), ids=lambda p: p.parent.name)
def test_generated_profile_tracks_like_hand_written(path, tmp_path):
    hand = load_robot_config(path)
    legs_only = "L_Wrist" not in hand["joint_mapping"]  # a lower-body profile (no arms)
    generated_path = tmp_path / "generated.json"
    write_profile(hand["urdf_path"], generated_path, legs_only=legs_only)
    generated = load_robot_config(generated_path)
    assert set(generated["joint_mapping"]) >= {"Pelvis", "L_Hip", "R_Hip", "L_Knee", "R_Knee", "L_Ankle", "R_Ankle"}

    rt = from_profile(generated)
    assert rt.validate_joint_mapping() == []
    result = rt.retarget(demo_motion(duration=3.0))
    generated_error = tracking_errors(rt, result).mean()
    _, hand_errors = clip_errors(str(path), "demo")
    assert generated_error <= TOLERANCE * hand_errors.mean(), (
        f"{path.parent.name}: generated profile tracks the demo clip with mean error "
        f"{generated_error:.4f} m, hand-written {hand_errors.mean():.4f} m"
    )


def test_g1_urdf_end_to_end(g1_urdf_path, tmp_path, capsys):
    output = tmp_path / "g1.json"
    assert main(["make-profile", str(g1_urdf_path), "--output", str(output)]) == 0
    printed = capsys.readouterr().out
    assert "mapped:" in printed and "not mapped:" in printed and f"wrote: {output}" in printed
    profile = load_robot_config(output)
    assert profile["urdf_path"] == str(g1_urdf_path.resolve())
    mapping = profile["joint_mapping"]
    assert mapping["Pelvis"] == "pelvis" and mapping["L_Hip"] == "left_hip_pitch_link"
    assert mapping["L_Foot"] == "left_ankle_roll_link" and mapping["Head"] == "head_link"
    assert profile["retargeting"]["foot_bodies"] == ["left_ankle_roll_link", "right_ankle_roll_link"]
    rt = from_profile(profile)
    result = rt.retarget(t_pose())
    assert np.all(np.isfinite(result.qpos))
    assert tracking_errors(rt, result).mean() < 0.02


def test_synthetic_humanoid_profile(tmp_path):
    """A humanoid with plain link names and one joint per shoulder: every chain is found."""
    path = write_humanoid_urdf(tmp_path / "robot")
    profile, report = make_profile(path, name="mini")
    mapping = profile["source"][0]["joint_mapping"]
    assert profile["robot"]["name"] == "mini" and set(mapping) <= set(SMPLX_BODY_JOINTS)
    for target in ("Pelvis", "L_Hip", "R_Knee", "L_Ankle", "R_Shoulder", "L_Elbow", "R_Wrist", "Spine2", "Head"):
        assert target in mapping, "\n".join(report)
    assert mapping["L_Hip"] != mapping["R_Hip"]
    written = tmp_path / "mini.json"
    written.write_text(json.dumps(profile))
    assert load_robot_config(written)["joint_mapping"] == mapping


LEG = """<body name="{n}_hip" pos="{x} {y} 0"><joint name="{n}_hip_joint" axis="1 0 0" range="-1 1"/>
  <geom type="sphere" size="0.04"/>
  <body name="{n}_thigh" pos="0 0 0"><joint name="{n}_thigh_joint" axis="0 1 0" range="-2 2"/>
    <geom type="capsule" fromto="0 0 0 0 0 -0.2" size="0.02"/>
    <body name="{n}_calf" pos="0 0 -0.2"><joint name="{n}_calf_joint" axis="0 1 0" range="-2.5 0.5"/>
      <geom type="capsule" fromto="0 0 0 0 0 -0.2" size="0.015"/><geom type="sphere" pos="0 0 -0.2" size="0.03"/>
    </body></body></body>"""


def _write_mjcf(path, legs, root_z=0.45):
    bodies = "".join(LEG.format(n=n, x=x, y=y) for n, x, y in legs)
    path.write_text(
        f'<mujoco><worldbody><body name="trunk" pos="0 0 {root_z}"><geom type="box" size="0.3 0.12 0.06"/>'
        f"{bodies}</body></worldbody></mujoco>"
    )
    return path


@pytest.mark.parametrize(
    "legs, message",
    [
        ([("FL", 0.25, 0.1), ("FR", 0.25, -0.1), ("RL", -0.25, 0.1), ("RR", -0.25, -0.1)], "quadruped"),
        ([("L", 0.0, 0.1), ("R", 0.0, -0.1)], "no pair of arms"),
        ([("L", 0.0, 0.1)], "a humanoid needs one leg on each side"),
    ],
    ids=["quadruped", "legs without arms", "one leg"],
)
def test_not_a_humanoid_is_refused(tmp_path, capsys, legs, message):
    robot = _write_mjcf(tmp_path / "robot.xml", legs)
    output = tmp_path / "profile.json"
    assert main(["make-profile", str(robot), "--output", str(output)]) == 1
    error = capsys.readouterr().err
    assert "not a biped humanoid" in error and message in error and str(robot) in error
    assert not output.exists()


def test_legs_only_accepts_a_lower_body(tmp_path):
    robot = _write_mjcf(tmp_path / "legs.xml", [("L", 0.0, 0.1), ("R", 0.0, -0.1)])
    with pytest.raises(NotHumanoidError, match="legs_only"):
        make_profile(robot)
    profile, report = make_profile(robot, legs_only=True)
    mapping = profile["source"][0]["joint_mapping"]
    assert mapping["Pelvis"] == "trunk" and mapping["L_Hip"] == "L_hip" and "L_Wrist" not in mapping
    assert any("no arms" in line for line in report)
