"""The robot's contact model for the solver: collision spheres, the two feet and their sole
probes, and the sphere pairs tested for self-collision (robot/collision.py builds each)."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from .collision import (
    RobotSpheres,
    default_pose_data,
    foot_sole_probes,
    robot_spheres,
    self_collision_pairs,
    sphere_world_centers,
)


@dataclass(frozen=True)
class ContactModel:
    """spheres (S); feet: (left, right) body names; probes: (body, foot index, (P_f, 3) points)
    per foot; self_pairs (Q, 2) sphere index pairs."""

    spheres: RobotSpheres
    feet: tuple[str, str]
    probes: list
    self_pairs: np.ndarray


def foot_bodies(model: mujoco.MjModel, spheres: RobotSpheres) -> tuple[str, str]:
    """(left, right): on each side of the root (+y is left), the body whose collision spheres
    reach lowest at the default pose."""
    data = default_pose_data(model)
    bottoms = sphere_world_centers(data, spheres)[:, 2] - np.asarray(spheres.radii)
    root_y = data.xpos[1, 1]
    feet = []
    for side in (1.0, -1.0):
        lowest, best = np.inf, None
        for body in np.unique(np.asarray(spheres.body_ids)):
            if side * (data.xpos[body, 1] - root_y) <= 0:
                continue
            z = bottoms[np.asarray(spheres.body_ids) == body].min()
            if z < lowest:
                lowest, best = z, body
        if best is None:
            raise ValueError("cannot find a foot on each side of the robot's root body")
        feet.append(model.body(int(best)).name)
    return feet[0], feet[1]


def build_contact_model(model: mujoco.MjModel, feet: tuple[str, str] | None = None) -> ContactModel:
    """The contact model of model; feet defaults to foot_bodies()."""
    spheres = robot_spheres(model)
    feet = tuple(feet) if feet else foot_bodies(model, spheres)
    sole = foot_sole_probes(model, list(feet))
    probes = [(name, index, sole[name]) for index, name in enumerate(feet)]
    return ContactModel(spheres, feet, probes, self_collision_pairs(spheres, model))
