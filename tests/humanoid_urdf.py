"""A small test humanoid URDF (11 revolute joints, 1.32 m tall) written on demand.

Layout in the pelvis frame (z up, x forward, y left), standing straight at zero joint angles:
pelvis box (z -0.05..0.05); legs: hip (y +-0.08, z -0.05), thigh cylinder 0.3 m, knee, shin
cylinder 0.3 m, ankle at z -0.65, foot mesh box (meshes/foot.stl, 0.2 x 0.08 x 0.05) whose sole
is at z -0.70; waist joint at z 0.05, torso box 0.3 m; head sphere (r 0.1) on a fixed joint with
its top at z 0.62; arms: shoulder, upper-arm cylinder, elbow, forearm cylinder, hand sphere.
"""

from __future__ import annotations

from pathlib import Path

import trimesh

HUMANOID_HEIGHT = 1.32
HUMANOID_SOLE_Z = -0.70
HUMANOID_JOINTS = (
    "waist_joint",
    "left_shoulder_joint", "left_elbow_joint",
    "right_shoulder_joint", "right_elbow_joint",
    "left_hip_joint", "left_knee_joint", "left_ankle_joint",
    "right_hip_joint", "right_knee_joint", "right_ankle_joint",
)  # fmt: skip  (qpos order: MuJoCo's depth-first body order)
# name -> (lower, upper) for a few joints, as written below
HUMANOID_LIMITS = {"left_knee_joint": (0.0, 2.5), "waist_joint": (-1.0, 1.0)}

_INERTIAL = (
    '<inertial><mass value="{m}"/>'
    '<inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>'
)


def _link(name: str, geometry: str, xyz: str, mass: float = 1.0, visual: bool = False) -> str:
    """A link with an inertial, one collision geometry and optionally the same as visual."""
    geom = f'<origin xyz="{xyz}"/><geometry>{geometry}</geometry>'
    vis = f"<visual>{geom}</visual>" if visual else ""
    inertial = _INERTIAL.format(m=mass)
    return f'<link name="{name}">{inertial}{vis}<collision>{geom}</collision></link>'


def _joint(name: str, parent: str, child: str, xyz: str, limits=None, axis="0 1 0") -> str:
    """A revolute joint with limits, or a fixed joint when limits is None."""
    kind = "fixed" if limits is None else "revolute"
    text = f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
    text += f'<origin xyz="{xyz}" rpy="0 0 0"/>'
    if limits is not None:
        text += f'<axis xyz="{axis}"/>'
        text += f'<limit lower="{limits[0]}" upper="{limits[1]}" effort="100" velocity="10"/>'
    return text + "</joint>"


def write_humanoid_urdf(directory: Path, legs: bool = True, arms: bool = True) -> Path:
    """Write humanoid.urdf and meshes/foot.stl into directory; return the URDF path. legs,
    arms: False leaves out the thighs, shins and feet or the upper arms, forearms and hands."""
    directory = Path(directory)
    (directory / "meshes").mkdir(parents=True, exist_ok=True)
    trimesh.creation.box(extents=(0.2, 0.08, 0.05)).export(directory / "meshes" / "foot.stl")

    waist, knee = HUMANOID_LIMITS["waist_joint"], HUMANOID_LIMITS["left_knee_joint"]
    parts = [
        _link("pelvis", '<box size="0.15 0.25 0.1"/>', "0 0 0", mass=5.0),
        _link("torso", '<box size="0.2 0.25 0.3"/>', "0 0 0.15", mass=8.0, visual=True),
        _link("head", '<sphere radius="0.1"/>', "0 0 0.12", mass=2.0),
        _joint("waist_joint", "pelvis", "torso", "0 0 0.05", waist, axis="0 0 1"),
        _joint("head_joint", "torso", "head", "0 0 0.35"),
    ]
    for side, sign in (("left", 1), ("right", -1)):
        thigh, shin, foot = f"{side}_thigh", f"{side}_shin", f"{side}_foot"
        upper, fore, hand = f"{side}_upper_arm", f"{side}_forearm", f"{side}_hand"
        parts += [
            _link(thigh, '<cylinder radius="0.04" length="0.3"/>', "0 0 -0.15"),
            _link(shin, '<cylinder radius="0.035" length="0.3"/>', "0 0 -0.15"),
            _link(foot, '<mesh filename="meshes/foot.stl"/>', "0.03 0 -0.025", 0.5),
            _joint(f"{side}_hip_joint", "pelvis", thigh, f"0 {0.08 * sign} -0.05", (-1.5, 1.0)),
            _joint(f"{side}_knee_joint", thigh, shin, "0 0 -0.3", knee),
            _joint(f"{side}_ankle_joint", shin, foot, "0 0 -0.3", (-0.8, 0.8)),
        ] if legs else []
        parts += [
            _link(upper, '<cylinder radius="0.03" length="0.25"/>', "0 0 -0.125", 0.8),
            _link(fore, '<cylinder radius="0.025" length="0.18"/>', "0 0 -0.09", 0.5),
            _link(hand, '<sphere radius="0.04"/>', "0 0 0", 0.3),
            _joint(f"{side}_shoulder_joint", "torso", upper, f"0 {0.17 * sign} 0.28", (-3.0, 3.0)),
            _joint(f"{side}_elbow_joint", upper, fore, "0 0 -0.25", (0.0, 2.5)),
            _joint(f"{side}_wrist_joint", fore, hand, "0 0 -0.2"),
        ] if arms else []
    path = directory / "humanoid.urdf"
    body = "\n".join(parts)
    path.write_text(f'<?xml version="1.0"?>\n<robot name="test_humanoid">\n{body}\n</robot>\n')
    return path
