"""make-profile: generated profiles track the demo clip about as well as the hand-written ones
on every shipped robot, the G1 URDF works end to end, and non-humanoids are refused.

"As well": the generated profile's mean demo-clip tracking error is at most 1.2 x the
hand-written profile's (both measured here, with robot_tracking's demo clip), on the G1 (arms
and legs) and the Berkeley humanoid (legs only); on the other shipped robots the generated
profile is checked without a solve (it loads, its bodies exist, it maps the legs), each solve
of a generated profile being a compiled program of its own (30-45 s of the suite's time).
"""

from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pytest
from humanoid_urdf import write_humanoid_urdf
from robot_tracking import DEMO_SECONDS, clip_errors, shipped_profiles, tracking_errors

from omniretarget_jax.body.conventions import CONVENTIONS, convention_entry
from omniretarget_jax.body.names import SMPLX_BODY_JOINTS
from omniretarget_jax.cli import main
from omniretarget_jax.demo import demo_motion, t_pose
from omniretarget_jax.retargeter import from_profile
from omniretarget_jax.robot import load_robot_config
from omniretarget_jax.robot.make_profile import NotHumanoidError, make_profile, write_profile

TOLERANCE = 1.2
TRACKED = ("unitree_g1", "berkeley_humanoid")  # robots whose generated profile is solved here


@pytest.mark.parametrize("path", shipped_profiles(), ids=lambda p: p.parent.name)
def test_generated_profile_tracks_like_hand_written(path, tmp_path):
    hand = load_robot_config(path)
    legs_only = "L_Wrist" not in hand.joint_mapping  # a lower-body profile (no arms)
    generated_path = tmp_path / "generated.json"
    write_profile(hand.urdf_path, generated_path, legs_only=legs_only)
    generated = load_robot_config(generated_path)
    assert set(generated.joint_mapping) >= {"Pelvis", "L_Hip", "R_Hip", "L_Knee", "R_Knee", "L_Ankle", "R_Ankle"}

    rt = from_profile(generated)
    assert rt.validate_joint_mapping() == []
    if path.parent.name not in TRACKED:
        return
    result = rt.retarget(demo_motion(duration=DEMO_SECONDS))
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
    assert profile.urdf_path == str(g1_urdf_path.resolve())
    mapping = profile.joint_mapping
    assert mapping["Pelvis"] == "pelvis" and mapping["L_Hip"] == "left_hip_pitch_link"
    assert mapping["L_Foot"] == "left_ankle_roll_link" and mapping["Head"] == "head_link"
    assert profile.retargeting.scene.foot_bodies == ("left_ankle_roll_link", "right_ankle_roll_link")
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
    assert load_robot_config(written).joint_mapping == mapping
    # One entry per shipped convention: the same bodies under its names.
    assert [(e["name"], e["type"]) for e in profile["source"]] == [
        ("smplx", "smplx"), ("mocap", "joint_positions"), ("bvh", "bvh"), ("cmu", "asf")
    ]
    for source, pelvis, knee, wrist in (("mocap", "Hips", "LeftLeg", "RightHand"), ("cmu", "root", "lfemur", "rradius")):
        entry = load_robot_config(written, source=source)
        assert entry.joint_mapping[pelvis] == mapping["Pelvis"]
        assert entry.joint_mapping[knee] == mapping["L_Knee"] and entry.joint_mapping[wrist] == mapping["R_Wrist"]
        assert len(entry.joint_mapping) == len(mapping)


def test_written_profile_names_its_model_relative_to_itself(tmp_path):
    path = write_humanoid_urdf(tmp_path / "a" / "robot")
    output = tmp_path / "a" / "profiles" / "mini.json"
    write_profile(path, output, name="mini")
    raw = json.loads(output.read_text())
    assert raw["robot"]["urdf_path"] == os.path.join("..", "robot", "humanoid.urdf")
    shutil.copytree(tmp_path / "a", tmp_path / "b")  # the folder moves with its profile
    moved = load_robot_config(tmp_path / "b" / "profiles" / "mini.json", source="bvh")
    assert moved.urdf_path == str((tmp_path / "b" / "robot" / "humanoid.urdf").resolve())


@pytest.mark.parametrize("path", shipped_profiles(), ids=lambda p: p.parent.name)
def test_shipped_entries_follow_the_conventions(path):
    """Every shipped profile's mocap, bvh and cmu entries are its smplx mapping renamed, plus
    the targets an entry gives their own points (target_offsets: G1's mocap toes)."""
    raw = json.loads(path.read_text())
    entries = {e["name"]: e for e in raw["source"]}
    for convention in CONVENTIONS:
        expected, _ = convention_entry(convention, entries["smplx"]["joint_mapping"])
        entry = dict(entries[convention.name])
        own = entry.pop("target_offsets", {})
        entry["joint_mapping"] = {t: b for t, b in entry["joint_mapping"].items() if t not in own}
        assert entry == expected, convention.name
        mapping = load_robot_config(path, source=convention.type).joint_mapping
        assert {t: b for t, b in mapping.items() if t not in own} == expected["joint_mapping"]


@pytest.mark.parametrize("legs_only", [False, True])
def test_a_robot_without_legs_is_refused_for_its_legs(tmp_path, legs_only):
    """Arms hanging to the lowest point are not taken for legs, with or without --legs-only."""
    path = write_humanoid_urdf(tmp_path / "robot", legs=False)
    with pytest.raises(NotHumanoidError, match="no legs") as info:
        make_profile(path, legs_only=legs_only)
    assert str(path) in str(info.value) and "(left_forearm, right_forearm)" in str(info.value) and "arms" in str(info.value)
    flags = ["make-profile", str(path), "--output", str(tmp_path / "p.json")] + (["--legs-only"] if legs_only else [])
    assert main(flags) != 0 and not (tmp_path / "p.json").exists()


def test_a_robot_without_arms_gets_a_lower_body_profile_with_legs_only(tmp_path):
    path = write_humanoid_urdf(tmp_path / "robot", arms=False)
    with pytest.raises(NotHumanoidError, match="no pair of arms.*--legs-only"):
        make_profile(path)
    profile, report = make_profile(path, legs_only=True)
    mapping = profile["source"][0]["joint_mapping"]
    assert mapping["L_Knee"] == "left_shin" and "L_Wrist" not in mapping and "Spine2" not in mapping
    spine1 = next(line for line in report if line.split()[:1] == ["Spine1"])
    assert "Spine2" in spine1 and "not mapped either" in spine1 and "one spine target" not in spine1
