"""Which source targets drive which robot bodies, and where on the body (link offsets)."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from .collision import default_pose_data


@dataclass(frozen=True)
class KeypointMapping:
    """K mapped points: source target names, robot bodies, body-frame offsets (K, 3)."""

    target_names: tuple[str, ...]
    body_names: tuple[str, ...]
    offsets: np.ndarray


def build_mapping(
    joint_mapping: dict,
    source_target_names: list[str] | tuple[str, ...],
    model: mujoco.MjModel,
    link_offset_config: dict | None = None,
    target_offsets: dict | None = None,
) -> KeypointMapping:
    """Check joint_mapping (source name -> body name) against the source names and the model.

    link_offset_config: {body name: [dx, dy, dz]} body-frame offsets in metres.
    target_offsets: {source target: [dx, dy, dz]}, that target's offset in its body's frame,
    in place of its body's link_offset_config (two targets on one body, e.g. ankle and toe);
    entries of targets joint_mapping does not map are not used.
    Raises ValueError naming an unknown target, a body the model lacks or a bad offset.
    """
    if not joint_mapping:
        raise ValueError("joint_mapping is empty: map at least one source target to a robot body")
    known_targets = list(source_target_names)
    bodies = {model.body(i).name for i in range(model.nbody)}
    offsets_config = dict(link_offset_config or {})
    for body, offset in offsets_config.items():
        if body not in bodies:
            raise ValueError(f"link_offset_config names body {body!r}, which the robot model lacks")
        if np.shape(offset) != (3,) or not np.all(np.isfinite(np.asarray(offset, float))):
            raise ValueError(f"link_offset_config[{body!r}] must be 3 finite numbers, got {offset!r}")
    target_offsets = dict(target_offsets or {})
    for target, offset in target_offsets.items():
        if np.shape(offset) != (3,) or not np.all(np.isfinite(np.asarray(offset, float))):
            raise ValueError(f"target_offsets[{target!r}] must be 3 finite numbers, got {offset!r}")
    targets, body_names, offsets = [], [], []
    for target, body in joint_mapping.items():
        if target not in known_targets:
            raise ValueError(
                f"joint_mapping target {target!r} is not a source target; known: {known_targets}"
            )
        if body not in bodies:
            raise ValueError(
                f"joint_mapping maps {target!r} to robot body {body!r}, which the robot model lacks"
            )
        targets.append(target)
        body_names.append(body)
        offset = target_offsets[target] if target in target_offsets else offsets_config.get(body, (0.0, 0.0, 0.0))
        offsets.append(np.asarray(offset, dtype=float))
    return KeypointMapping(tuple(targets), tuple(body_names), np.stack(offsets))


def untracked_joints(model: mujoco.MjModel, mapping: KeypointMapping, tolerance: float = 1e-9) -> tuple[str, ...]:
    """Names of the non-free joints that move no mapped point at the default pose: the column
    of joint j in every point's position Jacobian dp_k/dq_j is below tolerance (m/rad), e.g. a
    wrist joint whose axis runs through the wrist point. The interaction-mesh objective does
    not see them, so only a prior holds them (SolveSettings.untracked_joint_prior_weight)."""
    data = default_pose_data(model)
    mujoco.mj_comPos(model, data)
    moved = np.zeros(model.nv)
    jacobian = np.zeros((3, model.nv))
    for body, offset in zip(mapping.body_names, mapping.offsets):
        b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
        point = data.xpos[b] + data.xmat[b].reshape(3, 3) @ offset
        mujoco.mj_jac(model, data, jacobian, None, point, b)
        moved = np.maximum(moved, np.linalg.norm(jacobian, axis=0))
    names = []
    for j in range(model.njnt):
        if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_FREE and moved[model.jnt_dofadr[j]] < tolerance:
            names.append(model.joint(j).name)
    return tuple(names)


def mapping_problems(model, joint_mapping: dict, source_target_names) -> list[str]:
    """Problems of a joint mapping (source target name -> robot body name) for a mujoco.MjModel
    and a source's target names: targets the source lacks, bodies the robot lacks ([] if none)."""
    bodies = {model.body(i).name for i in range(model.nbody)}
    missing = [target for target in joint_mapping if target not in source_target_names]
    problems = []
    if missing:
        problems.append(
            f"source target{'s' * (len(missing) > 1)} {', '.join(map(repr, missing))} not among the source's "
            f"{len(source_target_names)} targets {list(source_target_names)}"
        )
    for target, body in joint_mapping.items():
        if body not in bodies:
            problems.append(f"robot body {body!r} (for {target!r}) is not in the robot model")
    return problems
