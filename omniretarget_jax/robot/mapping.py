"""Which source targets drive which robot bodies, and where on the body (link offsets)."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np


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
) -> KeypointMapping:
    """Check joint_mapping (source name -> body name) against the source names and the model.

    link_offset_config: {body name: [dx, dy, dz]} body-frame offsets in metres.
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
        offsets.append(np.asarray(offsets_config.get(body, (0.0, 0.0, 0.0)), dtype=float))
    return KeypointMapping(tuple(targets), tuple(body_names), np.stack(offsets))
