"""The robot's contact model for the solver: collision spheres, the two feet and their sole
probes, and the sphere pairs tested for self-collision (robot/collision.py builds each); and
the heights of the mapped points on the feet above their soles, where preparation grounds the
source's foot targets."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from .collision import (
    RobotSpheres,
    rigid_root,
    default_pose_data,
    foot_sole_probes,
    robot_spheres,
    self_collision_pairs,
    sphere_world_centers,
)
from .mapping import KeypointMapping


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


def foot_keypoint_heights(
    model: mujoco.MjModel,
    mapping: KeypointMapping,
    contact: ContactModel,
    sphere_clearance: float | None = None,
) -> dict[str, float]:
    """Source target name -> h_k (m) for every mapped point k on a foot (its body welded to one
    of contact.feet): its height above the ground when the robot stands on that foot at the
    default pose,

        h_k = z_k - floor_f,   z_k = (x_b + R_b o_k)_z  (o_k the point's body-frame offset),

    floor_f being the lowest sole probe of the foot, min_p (x_f + R_f p)_z, or with
    sphere_clearance (m; the solver's hard constraints) the lowest bottom of the foot's
    collision spheres less that clearance, min_s (c_s,z - r_s) - sphere_clearance: where the
    feet rest when every sphere keeps that clearance (the spheres bulge below a flat sole,
    robot/collision.py). Raises ValueError for a foot that carries no mapped point.
    """
    data = default_pose_data(model)
    body_id = lambda name: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)  # noqa: E731
    points = list(zip(mapping.target_names, map(body_id, mapping.body_names), mapping.offsets))
    sphere_bottoms = sphere_world_centers(data, contact.spheres)[:, 2] - np.asarray(contact.spheres.radii)
    sphere_roots = np.array([rigid_root(model, int(b)) for b in np.asarray(contact.spheres.body_ids)])
    heights = {}
    for foot, _, probes in contact.probes:
        body = body_id(foot)
        root = rigid_root(model, body)
        if sphere_clearance is None:
            floor = float(np.min(data.xpos[body, 2] + probes @ data.xmat[body].reshape(3, 3)[2]))
        else:
            floor = float(np.min(sphere_bottoms[sphere_roots == root])) - sphere_clearance
        on_foot = [(t, b, o) for t, b, o in points if rigid_root(model, b) == root]
        if not on_foot:
            raise ValueError(
                f"no source target is mapped to foot body {foot!r} (or a body welded to it): "
                "preparation grounds the source at the feet's mapped points"
            )
        for target, b, offset in on_foot:
            heights[target] = float(data.xpos[b, 2] + data.xmat[b].reshape(3, 3)[2] @ offset - floor)
    return heights
