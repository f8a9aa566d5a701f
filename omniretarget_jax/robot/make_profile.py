"""A robot profile for a humanoid the project has never seen, from its URDF or MJCF alone.

    model file --load (free base)--> default pose (qpos0, neutral joints)
               --tree topology--> pelvis, two legs, two arms, spine (pelvis to torso), head
               --joint axes--> hip/knee/ankle and shoulder/elbow/wrist centres
               --scaled human T-pose--> link offsets --> profile dict (nested schema)

Topology, at the default pose (+x forward, +y left, +z up, as in MuJoCo and ROS):
- a chain end is a moving body (one with hinge or slide joints) with no moving descendants;
- legs: the chain ends whose geometry reaches the ground, one per side (y sign); the pelvis is
  their lowest common ancestor. Two separate ground-reaching chains on one side (a quadruped)
  or no leg on a side is refused, and so are chains that start partway down the trunk (the
  trunk reaching more than TRUNK_BELOW_HIPS of the hip height below them): arms, not legs;
- arms: of the other chain ends, the one per side with the longest chain; the torso is the
  two arms' lowest common ancestor. No arms is refused unless ``legs_only``;
- head: the highest body (by its geometry) outside the limbs, pelvis and torso.

Joints of a limb, in chain order: the knee (elbow) is the joint that best combines a position
about 47% (39%) of the way along the limb, an axis across the limb, and a name hint ("knee",
"shank", "shin", "calf", "tibia"; "elbow", "forearm"); joints before it are the hip
(shoulder) group, joints after it the ankle (wrist) group. A group's centre is the point
closest to all its joint axes (least squares); the knee (elbow) point is the point of its axis
closest to the hip-ankle (shoulder-wrist) line.

Offsets: each SMPL-X target is put on a body that carries its centre (first choice: the body
of the group's first joint; a later body when that one is taken, since a body has one offset);
leg points and shoulders are then moved sideways to the scaled human's width (the human T-pose
of omniretarget_jax.demo scaled to the robot's height), the pelvis point to the human's height
above the hips, the spine point to the human's fraction of the pelvis-to-shoulder distance.

Source entries: "smplx" with that mapping, then one per convention of body.conventions ("mocap"
for the 53-name motion-capture convention, "bvh" for Mixamo BVH, "cmu" for CMU ASF/AMC): the
same bodies under that convention's names. write_profile writes urdf_path relative to the
profile file's folder.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from ..body.conventions import CONVENTIONS, convention_entry
from ..body.demo_skeleton import STANDING_HEIGHT, t_pose_positions
from ..body.names import SMPLX_BODY_JOINTS
from .model import detect_robot_height, load_robot_model, neutral_joint_pose

SIDES = ("left", "right")
PREFIX = {"left": "L_", "right": "R_"}
KNEE_HINTS = ("knee", "shank", "shin", "calf", "tibia")
ELBOW_HINTS = ("elbow", "forearm")
HIP_HINTS = ("hip", "thigh")
ANKLE_HINTS = ("ankle", "foot")
SHOULDER_HINTS = ("shoulder", "upper_arm", "upperarm")
WRIST_HINTS = ("wrist", "hand")
TORSO_HINTS = ("torso", "chest", "waist", "trunk")
KNEE_FRACTION = 0.47  # human hip-to-knee over hip-to-sole, along the leg
ELBOW_FRACTION = 0.39  # human shoulder-to-elbow over shoulder-to-fingertip
WRIST_FRACTION = 0.58  # human elbow-to-wrist over elbow-to-fingertip (robots without wrists)
GROUND_TOLERANCE = 0.05  # a leg's geometry ends within this fraction of the height of the ground
SPINE_TARGET = "Spine2"
# Legs start at the bottom of the trunk: the legs' branch body and its ancestors reach at most
# this fraction of the hip height below the hips (0.11 at most on the shipped robots; arms hanging
# beside a trunk: 0.78 on tests/humanoid_urdf.py without legs).
TRUNK_BELOW_HIPS = 0.4
ARM_TARGETS = ("L_Shoulder", "R_Shoulder", "L_Elbow", "R_Elbow", "L_Wrist", "R_Wrist", SPINE_TARGET)
PRIORITY = (
    "Pelvis", "L_Hip", "R_Hip", "L_Knee", "R_Knee", "L_Ankle", "R_Ankle", "L_Shoulder", "R_Shoulder",
    "L_Elbow", "R_Elbow", "L_Wrist", "R_Wrist", SPINE_TARGET, "Head", "L_Foot", "R_Foot",
)  # fmt: skip
HEAD_TOP_OFFSET = 0.12  # human head top above the Head joint (m, at 1.70 m)
ROBOT_SPECIFIC_SETTINGS = ("joint_prior_weights", "foot_bodies")


class NotHumanoidError(ValueError):
    """The model is not a biped humanoid (no two legs, or no arms)."""


@dataclass
class Limb:
    """One leg or arm: its bodies from the branch point outwards and its joint groups.

    proximal/distal: joint ids before and after the middle joint (hip/ankle, shoulder/wrist);
    middle: the knee or elbow joint id; centres: world points of hip, knee, ankle (or
    shoulder, elbow, wrist) at the default pose; end: the limb's far end (sole or fingertip).
    """

    bodies: list[int]
    proximal: list[int]
    middle: int
    distal: list[int]
    centres: list[np.ndarray]
    end: np.ndarray
    why: str


def make_profile(model_path: str | Path, name: str | None = None, legs_only: bool = False) -> tuple[dict, list[str]]:
    """(profile dict in the nested schema, report lines) for a humanoid URDF or MJCF file.

    legs_only: accept a biped without arms (a lower-body profile) instead of refusing it.
    Raises NotHumanoidError (naming the file) for a model that is not a biped humanoid.
    """
    model_path = Path(model_path).expanduser().resolve()
    model = load_robot_model(model_path)
    robot = _Robot(model)
    report = [f"robot model: {model_path}", f"{model.nbody - 1} bodies, {model.nq - 7} joints"]

    legs = _find_legs(robot, model_path)
    arms = _find_arms(robot, legs, model_path, legs_only)
    pelvis = robot.lca([legs[s][-1] for s in SIDES])
    torso = robot.lca([arms[s][-1] for s in SIDES]) if arms else None
    head = _find_head(robot, legs, arms, pelvis, torso)

    try:
        leg_limbs = {s: _segment(robot, legs[s], "leg") for s in SIDES}
        arm_limbs = {s: _segment(robot, arms[s], "arm") for s in SIDES} if arms else {}
    except NotHumanoidError as error:
        raise NotHumanoidError(f"{model_path}: not a biped humanoid: {error}") from None

    height, upright_note = _robot_height(robot, leg_limbs)
    scale = height / _HUMAN_HEIGHT
    human = {k: v * scale for k, v in _human_t_pose().items()}

    options = _options(robot, human, scale, pelvis, torso, head, leg_limbs, arm_limbs)
    chosen, offsets, unmapped = _assign(robot, options)

    for side in SIDES:
        foot = legs[side][-1]
        low = robot.lowest_point(robot.subtree(foot))
        report.append(
            f"{side} foot probe: lowest point of {robot.name(foot)}'s geometry, "
            f"{_fmt(robot.to_body(foot, low))} in its frame"
        )
        x = robot.points(robot.subtree(foot))[:, 0] - leg_limbs[side].centres[2][0]
        if -x.min() > 1.5 * x.max():
            report.append(
                f"warning: the {side} foot reaches further back (-x) than forward; the profile assumes "
                "the robot faces +x at its default pose"
            )

    report.append(f"pelvis: {robot.name(pelvis)} (where the two legs branch)")
    if torso is not None:
        report.append(f"torso: {robot.name(torso)} (where the two arms branch)")
    spine_path = robot.path_between(pelvis, torso) if torso is not None else []
    waist = [j for b in spine_path for j in robot.joints(b)]
    if waist:
        report.append("spine joints: " + ", ".join(model.joint(j).name for j in waist))
    for side in SIDES:
        report.append(f"{side} leg: {leg_limbs[side].why}")
        if arm_limbs:
            report.append(f"{side} arm: {arm_limbs[side].why}")
    report.append(f"head: {robot.name(head)}" if head is not None else "head: no separate head body")
    report.append(f"robot height: {height:.3f} m ({upright_note})")
    report.append("mapped:")
    mapping = {}
    for target in PRIORITY:
        if target in chosen:
            option = chosen[target]
            mapping[target] = robot.name(option.body)
            report.append(
                f"  {target:10s} -> {robot.name(option.body)}, offset {_fmt(offsets[option.body])}: {option.why}"
            )
    report.append("not mapped:")
    for target in SMPLX_BODY_JOINTS:
        if target in chosen:
            continue
        if target in unmapped:
            why = unmapped[target]
        elif target in ARM_TARGETS and not arms:
            why = "the robot has no arms (lower-body profile)"
        elif target == "Head":
            why = "no separate head body"
        elif target in ("L_Foot", "R_Foot"):
            why = "no body beyond the ankle"
        elif SPINE_TARGET in chosen:
            why = f"not used (one spine target, {SPINE_TARGET}, and no neck or collar targets)"
        else:
            why = f"not used (no spine target: {SPINE_TARGET}, the one used, is not mapped either; no neck or collar targets)"
        report.append(f"  {target:10s} {why}")

    priors = {}
    for j in waist:
        axis = np.abs(robot.data.xaxis[j])
        if axis[2] > 0.9 or axis[0] > 0.9:  # waist yaw or roll
            priors[model.joint(j).name] = 0.2
    retargeting = _default_retargeting()
    if priors:
        retargeting["joint_prior_weights"] = priors
    retargeting["foot_bodies"] = [robot.name(legs[s][-1]) for s in SIDES]
    profile = {
        "robot": {
            "name": name or model_path.stem,
            "urdf_path": str(model_path),
            "robot_height": None if upright_note.startswith("detected") else round(height, 4),
            "link_offset_config": {
                robot.name(b): _round(o) for b, o in offsets.items() if np.any(np.abs(o) > 5e-4)
            },
        },
        "retargeting": retargeting,
        "active_source": "smplx",
        "source": [
            {
                "name": "smplx",
                "type": "smplx",
                "source_target_names": list(SMPLX_BODY_JOINTS),
                "joint_mapping": mapping,
                "height_estimation": {"head": "Head", "feet": ["L_Foot", "R_Foot"], "head_top_offset": 0.12},
                "base_orientation": {"pelvis": "Pelvis", "left_hip": "L_Hip", "right_hip": "R_Hip", "spine": "Spine3"},
            }
        ],
        "make_profile_report": report,
    }
    for convention in CONVENTIONS:
        entry, skipped = convention_entry(convention, mapping)
        profile["source"].append(entry)
        note = f" (no {convention.name} name for {', '.join(skipped)})" if skipped else ""
        report.append(f"source entry {entry['name']!r} (type {entry['type']}): the mapping in its names{note}")
    return profile, report


def write_profile(model_path: str | Path, output: str | Path, name: str | None = None, legs_only: bool = False) -> list[str]:
    """make_profile, written as JSON to output with urdf_path relative to output's folder;
    returns the report lines."""
    profile, report = make_profile(model_path, name=name, legs_only=legs_only)
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    model = Path(profile["robot"]["urdf_path"])
    profile["robot"]["urdf_path"] = os.path.relpath(model, output.parent.resolve())
    output.write_text(json.dumps(profile, indent=2) + "\n")
    return report


# ---- the robot at its default pose -------------------------------------------------------------


class _Robot:
    """The model at its default pose (qpos0, neutral joints), feet on z = 0: tree and geometry."""

    def __init__(self, model: mujoco.MjModel):
        self.model = model
        self.data = mujoco.MjData(model)
        self.data.qpos[:] = model.qpos0
        self.data.qpos[7:] = neutral_joint_pose(model)
        mujoco.mj_kinematics(model, self.data)
        self.children = {b: [] for b in range(model.nbody)}
        for b in range(1, model.nbody):
            self.children[int(model.body_parentid[b])].append(b)
        self._points = {b: self._geom_points(b) for b in range(model.nbody)}
        every = np.concatenate([p for b, p in self._points.items() if b > 0 and len(p)] or [np.zeros((1, 3))])
        self.ground = float(every[:, 2].min())
        self.top = float(every[:, 2].max())

    def name(self, body: int) -> str:
        return self.model.body(body).name

    def joints(self, body: int) -> list[int]:
        """Hinge and slide joints of a body, in id order."""
        start, count = self.model.body_jntadr[body], self.model.body_jntnum[body]
        kinds = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
        return [j for j in range(start, start + count) if int(self.model.jnt_type[j]) in kinds]

    def parent(self, body: int) -> int:
        return int(self.model.body_parentid[body])

    def ancestors(self, body: int) -> list[int]:
        """body, its parent, ... up to the root body (the world excluded)."""
        chain = []
        while body > 0:
            chain.append(body)
            body = self.parent(body)
        return chain

    def subtree(self, body: int) -> list[int]:
        out, todo = [], [body]
        while todo:
            b = todo.pop()
            out.append(b)
            todo += self.children[b]
        return out

    def welded(self, body: int) -> list[int]:
        """Descendants rigidly attached to body (through bodies without joints), in tree order."""
        out, todo = [], [c for c in self.children[body] if not self.joints(c)]
        while todo:
            b = todo.pop(0)
            out.append(b)
            todo += [c for c in self.children[b] if not self.joints(c)]
        return out

    def lca(self, bodies: list[int]) -> int:
        common = None
        for b in bodies:
            chain = self.ancestors(b)
            common = chain if common is None else [c for c in chain if c in common]
        return common[0]

    def path_between(self, a: int, b: int) -> list[int]:
        """Bodies on the tree path from a to b, both included."""
        top = self.lca([a, b])
        up = self.ancestors(a)
        down = self.ancestors(b)
        return up[: up.index(top) + 1] + list(reversed(down[: down.index(top)]))

    def points(self, bodies) -> np.ndarray:
        """World points outlining the geometry of the bodies (N, 3), z measured from the ground."""
        parts = [self._points[b] for b in bodies if len(self._points[b])]
        if not parts:
            return np.zeros((0, 3))
        out = np.concatenate(parts).copy()
        out[:, 2] -= self.ground
        return out

    def lowest_point(self, bodies) -> np.ndarray:
        """The lowest geometry point (world, z from the ground); the mean of those within 2 mm."""
        pts = self.points(bodies)
        low = pts[pts[:, 2] <= pts[:, 2].min() + 0.002]
        return np.array([low[:, 0].mean(), low[:, 1].mean(), pts[:, 2].min()])

    def xpos(self, body: int) -> np.ndarray:
        p = self.data.xpos[body].copy()
        p[2] -= self.ground
        return p

    def anchor(self, joint: int) -> np.ndarray:
        p = self.data.xanchor[joint].copy()
        p[2] -= self.ground
        return p

    def axis(self, joint: int) -> np.ndarray:
        return self.data.xaxis[joint].copy()

    def to_body(self, body: int, point: np.ndarray) -> np.ndarray:
        """Body-frame coordinates of a world point (z from the ground)."""
        rot = self.data.xmat[body].reshape(3, 3)
        return rot.T @ (point - self.xpos(body))

    def _geom_points(self, body: int) -> np.ndarray:
        model, data = self.model, self.data
        out = []
        for g in range(model.body_geomadr[body], model.body_geomadr[body] + model.body_geomnum[body]):
            if model.body_geomnum[body] == 0 or model.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE:
                continue
            out.append(_geom_outline(model, data, g))
        return np.concatenate(out) if out else np.zeros((0, 3))


def _geom_outline(model: mujoco.MjModel, data: mujoco.MjData, g: int) -> np.ndarray:
    """World points (N, 3) on the extremes of one geom: mesh vertices, box corners, etc."""
    center = data.geom_xpos[g]
    rot = data.geom_xmat[g].reshape(3, 3)
    size = model.geom_size[g]
    kind = model.geom_type[g]
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    axes = np.concatenate([np.eye(3), -np.eye(3)])
    if kind == mujoco.mjtGeom.mjGEOM_MESH and model.geom_dataid[g] >= 0:
        mesh = model.geom_dataid[g]
        start, count = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
        return center + model.mesh_vert[start : start + count] @ rot.T
    if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
        return center + size[0] * axes
    if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
        ends = center + np.outer([-1, 1], rot[:, 2] * size[1])
        return (ends[:, None, :] + size[0] * axes[None]).reshape(-1, 3)
    if kind == mujoco.mjtGeom.mjGEOM_CYLINDER:
        angles = np.linspace(0, 2 * np.pi, 12, endpoint=False)
        rim = size[0] * (np.outer(np.cos(angles), rot[:, 0]) + np.outer(np.sin(angles), rot[:, 1]))
        return np.concatenate([center + rim + rot[:, 2] * size[1], center + rim - rot[:, 2] * size[1]])
    if kind == mujoco.mjtGeom.mjGEOM_BOX:
        return center + (signs * size) @ rot.T
    if kind == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
        return center + (axes * size) @ rot.T
    aabb = model.geom_aabb[g]
    return center + (aabb[:3] + signs * aabb[3:]) @ rot.T


# ---- topology ----------------------------------------------------------------------------------


def _chain_ends(robot: _Robot) -> list[int]:
    """Moving bodies without moving descendants (feet, hands, heads...)."""
    ends = []
    for b in range(1, robot.model.nbody):
        if robot.joints(b) and not any(robot.joints(c) for c in robot.subtree(b)[1:]):
            ends.append(b)
    return ends


def _side(robot: _Robot, body: int) -> str | None:
    """left (+y) or right (-y) of the root, by the end segment's geometry (or origin)."""
    pts = robot.points(robot.subtree(body))
    y = (pts[:, 1].mean() if len(pts) else robot.xpos(body)[1]) - robot.xpos(1)[1]
    height = robot.top - robot.ground
    if abs(y) < 0.02 * height:
        return None
    return "left" if y > 0 else "right"


def _find_legs(robot: _Robot, path: Path) -> dict:
    """{side: bodies from the pelvis's child to the foot}; raises NotHumanoidError."""
    height = robot.top - robot.ground
    grounded = {"left": [], "right": []}
    for end in _chain_ends(robot):
        pts = robot.points(robot.subtree(end))
        moving = sum(len(robot.joints(b)) for b in robot.ancestors(end))
        if len(pts) and pts[:, 2].min() <= GROUND_TOLERANCE * height and moving >= 2:
            side = _side(robot, end)
            if side is not None:
                grounded[side].append(end)
    found = len(grounded["left"]) + len(grounded["right"])
    if not grounded["left"] or not grounded["right"]:
        raise NotHumanoidError(
            f"{path}: not a biped humanoid: found {found} jointed chain(s) reaching the ground at the "
            f"default pose (left: {[robot.name(b) for b in grounded['left']]}, right: "
            f"{[robot.name(b) for b in grounded['right']]}); a humanoid needs one leg on each side"
        )
    pelvis = robot.lca(grounded["left"] + grounded["right"])
    legs = {}
    for side in SIDES:
        foot = robot.lca(grounded[side])
        if foot == pelvis or foot in robot.ancestors(pelvis):
            names = [robot.name(b) for b in grounded[side]]
            raise NotHumanoidError(
                f"{path}: not a biped humanoid: {len(names)} separate legs reach the ground on the {side} "
                f"side ({', '.join(names)}), branching at {robot.name(pelvis)} (a quadruped or multi-legged robot?)"
            )
        chain = robot.ancestors(foot)
        legs[side] = list(reversed(chain[: chain.index(pelvis)]))
    hips = min(robot.xpos(legs[s][0])[2] for s in SIDES)
    trunk = robot.points(robot.ancestors(pelvis))
    if len(trunk) and hips - trunk[:, 2].min() > TRUNK_BELOW_HIPS * hips:
        ends = [robot.name(legs[s][-1]) for s in SIDES]
        raise NotHumanoidError(
            f"{path}: not a biped humanoid: no legs. The two chains reaching the ground ({', '.join(ends)})"
            f" branch from {robot.name(pelvis)} {hips:.2f} m above it, and the trunk ({robot.name(pelvis)} and"
            f" its parents) reaches down to {trunk[:, 2].min():.2f} m beside them, as it does between hanging"
            " arms; legs start at the bottom of the trunk"
        )
    return legs


def _find_arms(robot: _Robot, legs: dict, path: Path, legs_only: bool) -> dict:
    """{side: bodies from the torso's child to the hand}, or {} for legs_only robots."""
    in_legs = {b for s in SIDES for b in robot.subtree(legs[s][0])}
    candidates = {"left": [], "right": []}
    for end in _chain_ends(robot):
        if end in in_legs:
            continue
        side = _side(robot, end)
        moving = sum(len(robot.joints(b)) for b in robot.ancestors(end))
        if side is not None and moving >= 2:
            candidates[side].append(end)
    if not candidates["left"] or not candidates["right"]:
        found = [robot.name(b) for s in SIDES for b in candidates[s]]
        message = (
            f"{path}: not a biped humanoid: no pair of arms (jointed chains to the left and right "
            f"besides the legs; found {found or 'none'})"
        )
        if legs_only:
            return {}
        raise NotHumanoidError(message + "; pass legs_only (--legs-only) for a lower-body profile")

    def length(end: int) -> float:
        chain = robot.ancestors(end)
        return sum(np.linalg.norm(robot.xpos(a) - robot.xpos(b)) for a, b in zip(chain, chain[1:]))

    tips = {s: max(candidates[s], key=length) for s in SIDES}
    torso = robot.lca(list(tips.values()))
    arms = {}
    for side in SIDES:
        chain = list(reversed(robot.ancestors(tips[side])))
        chain = chain[chain.index(torso) + 1 :]
        hand = robot.lca([e for e in candidates[side] if e in robot.subtree(chain[0])])
        arms[side] = chain[: chain.index(hand) + 1]
    return arms


def _find_head(robot: _Robot, legs: dict, arms: dict, pelvis: int, torso: int | None) -> int | None:
    """The highest body outside limbs, pelvis and torso, above the shoulders; None if none."""
    taken = {pelvis, torso}
    for limbs in (legs, arms):
        for side in limbs:
            taken |= set(robot.subtree(limbs[side][0]))
    if torso is not None:
        floor = max(robot.xpos(arms[s][0])[2] for s in SIDES)
    else:
        floor = robot.xpos(pelvis)[2]
    best, best_top = None, -np.inf
    tops = {}
    for b in range(1, robot.model.nbody):
        pts = robot.points([b])
        if b in taken or not len(pts) or pts[:, 2].max() <= floor:
            continue
        tops[b] = pts[:, 2].max()
    if not tops:
        return None
    highest = max(tops.values())
    height = robot.top - robot.ground
    named = [b for b in tops if "head" in robot.name(b).lower() and tops[b] >= highest - 0.05 * height]
    for b in named or tops:
        if tops[b] > best_top:
            best, best_top = b, tops[b]
    return best


# ---- limb joints -------------------------------------------------------------------------------


def _segment(robot: _Robot, bodies: list[int], kind: str) -> Limb:
    """Split a leg or arm into proximal group, middle joint, distal group and their centres."""
    joints = [j for b in bodies for j in robot.joints(b)]
    model = robot.model
    side_name = robot.name(bodies[-1])
    if len(joints) < 2:
        raise NotHumanoidError(f"{kind} ending at {side_name} has {len(joints)} joint(s); need at least 2")
    anchors = [robot.anchor(j) for j in joints]
    end_bodies = robot.subtree(bodies[-1])
    if kind == "leg":
        end = robot.lowest_point(end_bodies)
    else:
        pts = robot.points(end_bodies)
        end = pts[np.argmax(np.linalg.norm(pts - anchors[0], axis=1))] if len(pts) else anchors[-1]
    stops = anchors + [end]
    steps = [np.linalg.norm(b - a) for a, b in zip(stops, stops[1:])]
    total = max(sum(steps), 1e-9)
    if kind == "leg":
        fraction, hints, others = KNEE_FRACTION, KNEE_HINTS, HIP_HINTS + ANKLE_HINTS
    else:
        fraction, hints, others = ELBOW_FRACTION, ELBOW_HINTS, SHOULDER_HINTS + WRIST_HINTS
    best, best_cost = None, np.inf
    for i in range(1, len(joints)):
        along = sum(steps[:i]) / total
        direction = anchors[i] - anchors[0]
        direction = direction / max(np.linalg.norm(direction), 1e-9)
        across = abs(float(robot.axis(joints[i]) @ direction))
        hint = _hint(model.joint(joints[i]).name, robot.name(int(model.jnt_bodyid[joints[i]])), hints, others)
        cost = abs(along - fraction) + 0.5 * across - 0.3 * hint
        if cost < best_cost:
            best, best_cost, best_info = i, cost, (along, across, hint)
    proximal, middle, distal = joints[:best], joints[best], joints[best + 1 :]
    top = _axes_centre(robot, proximal)
    if distal:
        bottom = _axes_centre(robot, distal)
    elif kind == "leg":
        bottom = end + np.array([0.0, 0.0, 0.04 * (robot.top - robot.ground)])
    else:
        bottom = anchors[best] + WRIST_FRACTION * (end - anchors[best])
    joint_point = _closest_on_axis(robot, middle, top, bottom)
    along, across, hint = best_info
    middle_name = "knee" if kind == "leg" else "elbow"
    why = (
        f"{' > '.join(robot.name(b) for b in bodies)}; {middle_name} joint "
        f"{model.joint(middle).name} ({along:.0%} along the limb, axis {1 - across:.0%} across it"
        f"{', name hint' if hint > 0 else ''}); {len(proximal)} joint(s) before, {len(distal)} after"
    )
    return Limb(bodies, proximal, middle, distal, [top, joint_point, bottom], end, why)


def _hint(joint: str, body: str, wanted: tuple, others: tuple) -> int:
    """+1 when the joint's name (else its body's) says wanted, -1 when it says another part."""
    for label in (joint.lower(), body.lower()):
        if any(h in label for h in wanted):
            return 1
        if any(h in label for h in others):
            return -1
    return 0


def _axes_centre(robot: _Robot, joints: list[int]) -> np.ndarray:
    """The point closest to all the joints' axis lines (least squares, pulled slightly to their
    anchors so parallel axes have an answer)."""
    if not joints:
        raise ValueError("no joints")
    a = np.zeros((3, 3))
    b = np.zeros(3)
    eps = 1e-3
    for j in joints:
        p, d = robot.anchor(j), robot.axis(j)
        proj = np.eye(3) - np.outer(d, d) if robot.model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE else np.eye(3)
        a += proj + eps * np.eye(3)
        b += proj @ p + eps * p
    return np.linalg.solve(a, b)


def _closest_on_axis(robot: _Robot, joint: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The point of the joint's axis line closest to the segment a-b's line."""
    p, d = robot.anchor(joint), robot.axis(joint)
    u = b - a
    u = u / max(np.linalg.norm(u), 1e-9)
    # minimise |p + t d - (a + s u)| over t, s
    m = np.array([[d @ d, -(d @ u)], [d @ u, -(u @ u)]])
    rhs = np.array([(a - p) @ d, (a - p) @ u])
    if abs(np.linalg.det(m)) < 1e-9:
        return p
    t, _ = np.linalg.solve(m, rhs)
    return p + t * d


# ---- height and the human reference ------------------------------------------------------------


def _robot_height(robot: _Robot, legs: dict) -> tuple[float, str]:
    """(height, note): detect_robot_height when the default pose stands with straight legs;
    else that height plus what straightening the legs would add."""
    height = detect_robot_height(robot.model)
    worst = 1.0
    for limb in legs.values():
        hip, knee, ankle = limb.centres
        straight = np.linalg.norm(ankle - hip) / max(np.linalg.norm(knee - hip) + np.linalg.norm(ankle - knee), 1e-9)
        worst = min(worst, straight, (hip[2] - ankle[2]) / max(np.linalg.norm(ankle - hip), 1e-9))
    if worst >= 0.97:
        return height, "detected from the default pose, which stands with straight legs"
    extra = max(
        np.linalg.norm(limb.centres[1] - limb.centres[0]) + np.linalg.norm(limb.centres[2] - limb.centres[1])
        - (limb.centres[0][2] - limb.centres[2][2])
        for limb in legs.values()
    )
    return height + extra, (
        f"the default pose does not stand straight (legs {worst:.0%} straight); "
        f"detected {height:.3f} m + {extra:.3f} m for straightened legs"
    )


_HUMAN_HEIGHT = 1.70


def _human_t_pose() -> dict:
    """The demo skeleton's T-pose joints {name: (3,)}, toes on z = 0 (1.70 m tall)."""
    frame = t_pose_positions()
    joints = dict(zip(SMPLX_BODY_JOINTS, frame))
    toe = min(joints["L_Foot"][2], joints["R_Foot"][2])
    assert abs(STANDING_HEIGHT - _HUMAN_HEIGHT) < 1e-9
    return {k: v - np.array([0.0, 0.0, toe]) for k, v in joints.items()}


# ---- targets and offsets -----------------------------------------------------------------------


@dataclass(frozen=True)
class Option:
    """One place for a target: a body, the world point at the default pose, and why."""

    body: int
    point: np.ndarray
    why: str


def _options(robot: _Robot, human: dict, scale: float, pelvis, torso, head, legs: dict, arms: dict) -> dict:
    """{SMPL-X target: [Option, ...] in order of preference}."""
    root_y = robot.xpos(1)[1]
    body_of = lambda j: int(robot.model.jnt_bodyid[j])  # noqa: E731
    options = {}

    def length(a: str, b: str) -> float:
        return float(np.linalg.norm(human[b] - human[a]))

    def unit(v: np.ndarray) -> np.ndarray:
        return v / max(np.linalg.norm(v), 1e-9)

    for side in SIDES:
        p = PREFIX[side]
        leg = legs[side]
        hip, knee, ankle = (c.copy() for c in leg.centres)
        for point, name in ((hip, "Hip"), (knee, "Knee"), (ankle, "Ankle")):
            point[1] = root_y + human[p + name][1]  # the human's stance width
        knee_p = hip + length(p + "Hip", p + "Knee") * unit(knee - hip)
        ankle_p = knee_p + length(p + "Knee", p + "Ankle") * unit(ankle - knee)
        hip_bodies = _unique(body_of(j) for j in leg.proximal)
        knee_body = body_of(leg.middle)
        ankle_bodies = _unique(body_of(j) for j in leg.distal)
        foot_bodies = ankle_bodies[-1:]
        width = "moved sideways to the human stance width"
        options[p + "Hip"] = [Option(b, hip, f"hip centre (closest point to the hip axes), {width}") for b in hip_bodies]
        options[p + "Knee"] = [
            Option(robot.parent(knee_body), knee_p, f"on the thigh line at the human thigh length from the hip, {width}"),
            Option(knee_body, knee, f"on the knee axis, {width}"),
        ]
        options[p + "Ankle"] = [
            Option(knee_body, ankle_p, f"on the shank line at the human shank length from the knee point, {width}")
        ] + [Option(b, ankle, f"ankle centre (closest point to the ankle axes), {width}") for b in ankle_bodies]
        toe = ankle.copy()
        foot_pts = robot.points(robot.subtree(leg.bodies[-1]))
        forward = human[p + "Foot"][0] - human[p + "Ankle"][0]
        toe[0] = leg.centres[2][0] + min(forward, 0.8 * (foot_pts[:, 0].max() - leg.centres[2][0]))
        toe[2] = foot_pts[:, 2].min() + human[p + "Foot"][2]
        options[p + "Foot"] = [Option(b, toe, "toe: on the sole, the human toe distance ahead of the ankle") for b in foot_bodies]

    hips = 0.5 * (options["L_Hip"][0].point + options["R_Hip"][0].point) if options["L_Hip"] else None
    human_hips = 0.5 * (human["L_Hip"] + human["R_Hip"])
    pelvis_point = hips + np.array([0.0, 0.0, human["Pelvis"][2] - human_hips[2]])
    options["Pelvis"] = [Option(pelvis, pelvis_point, "where the legs branch; point at the human pelvis height above the hip centres")]

    if arms:
        for side in SIDES:
            p = PREFIX[side]
            arm = arms[side]
            shoulder, elbow, wrist = (c.copy() for c in arm.centres)
            shift = root_y + human[p + "Shoulder"][1] - shoulder[1]
            shoulder_w = shoulder + np.array([0.0, shift, 0.0])
            elbow_p = shoulder_w + length(p + "Shoulder", p + "Elbow") * unit(elbow - shoulder)
            wrist_p = elbow_p + length(p + "Elbow", p + "Wrist") * unit(wrist - elbow)
            shoulder_bodies = _unique(body_of(j) for j in arm.proximal)
            elbow_body = body_of(arm.middle)
            hand_bodies = list(reversed(_unique(body_of(j) for j in arm.distal)))
            hanging = abs((elbow - shoulder)[2]) > abs((elbow - shoulder)[1])
            moved = np.array([0.0, shift if hanging else 0.0, 0.0])
            options[p + "Shoulder"] = [
                Option(b, shoulder_w, "shoulder centre (closest point to the shoulder axes), moved sideways to the human shoulder width")
                for b in shoulder_bodies
            ]
            options[p + "Elbow"] = [
                Option(robot.parent(elbow_body), elbow_p, "on the upper-arm line at the human upper-arm length from the shoulder"),
                Option(elbow_body, elbow + moved, "on the elbow axis"),
            ]
            options[p + "Wrist"] = [
                Option(elbow_body, wrist_p, "on the forearm line at the human forearm length from the elbow point")
            ] + [Option(b, wrist + moved, "wrist centre (closest point to the wrist axes)") for b in hand_bodies]
        spine = [b for b in robot.path_between(pelvis, torso) if b != pelvis]
        named = [b for b in spine if any(h in robot.name(b).lower() for h in TORSO_HINTS)]
        body = named[-1] if named else torso
        shoulders = 0.5 * (options["L_Shoulder"][0].point + options["R_Shoulder"][0].point)
        f = (human[SPINE_TARGET][2] - human["Pelvis"][2]) / (human["L_Shoulder"][2] - human["Pelvis"][2])
        where = "where the arms branch" if body == torso else "named like a torso, on the spine"
        options[SPINE_TARGET] = [
            Option(body, pelvis_point + f * (shoulders - pelvis_point), f"{where}; {f:.0%} of the way from the pelvis point to the shoulders (human proportion)")
        ]
    if head is not None:
        pts = robot.points([head])
        centre = 0.5 * (pts.min(0) + pts.max(0))
        centre[2] = max(pts[:, 2].min(), pts[:, 2].max() - HEAD_TOP_OFFSET * scale)
        options["Head"] = [Option(head, centre, "the highest body; centre, the human head-joint depth below its top")]
    return options


def _assign(robot: _Robot, options: dict) -> tuple[dict, dict, dict]:
    """Greedy choice, in PRIORITY order, of each target's first option whose body is free
    (a body carries one point; a body welded to the option's body serves as well).
    Returns ({target: Option}, {body: offset}, {target: why not})."""
    chosen, offsets, unmapped, used = {}, {}, {}, {}
    for target in PRIORITY:
        if not options.get(target):
            continue
        expanded = [
            Option(b, o.point, o.why if b == o.body else f"{o.why} (on {robot.name(b)}, welded to {robot.name(o.body)})")
            for o in options[target]
            for b in [o.body] + robot.welded(o.body)
        ]
        free = [o for o in expanded if o.body not in used]
        if not free:
            taken = ", ".join(f"{robot.name(o.body)} carries {used[o.body]}" for o in options[target])
            unmapped[target] = f"no free body ({taken}; one point per body)"
            continue
        option = free[0]
        used[option.body] = target
        chosen[target] = option
        offsets[option.body] = robot.to_body(option.body, option.point)
    return chosen, offsets, unmapped


def _unique(items) -> list:
    out = []
    for item in items:
        if item not in out:
            out.append(item)
    return out


def _default_retargeting() -> dict:
    """The shipped default profile's retargeting settings, less the robot-specific ones."""
    from .profile import default_profile_path

    raw = json.loads(default_profile_path().read_text()).get("retargeting", {})
    return {k: v for k, v in raw.items() if k not in ROBOT_SPECIFIC_SETTINGS}


def _round(v) -> list[float]:
    return [round(float(x), 4) + 0.0 for x in v]


def _fmt(v) -> str:
    return "[" + ", ".join(f"{x:+.3f}" for x in v) + "]"
