"""Robot and moving object (as in the OmniRetarget evaluation): penetration into the object, and
whether the hands keep their contact with it and their relation to it.

Penetration. body_object_distance gives, per frame and robot body, the least signed distance
of the body's collision points (geometry.CollisionSurface, radius r each) to the posed object,
d = c_t sdf(R_t^T (x - p_t) / c_t) - r (scene.objects.ObjectTrack.signed_distance); penetration()
of it gives the duration and depth, as for the terrain.

Contact. Hand h touches the object at frame t when its distance to the object is at most
`distance` (OBJECT_CONTACT_DISTANCE, 10 cm, as for the terrain): the signed distance to the
posed mesh, or, for a clip with object points only, the distance to the nearest object point.
contact_preservation() of the source's and the robot's hand distances gives the share of
source hand contacts the robot keeps.

Relation. The relation of a hand to the object is its offset in the object's frame,
u_t = R_t^T (h_t - p_t). Over the source's contact hand-frames the error is

    e_t = |u_t(robot) - u_t(source)| = |h_t(robot) - h_t(source)|      (rotations keep lengths)

whose mean and max say how well the hands hold the source's grip.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..scene.objects import ObjectTrack
from .geometry import CollisionSurface, body_points

OBJECT_CONTACT_DISTANCE = 0.10
HAND_TARGETS = ("L_Wrist", "R_Wrist", "LeftHand", "RightHand")  # source targets taken as hands
CELL = 0.04  # m, side of the cubes grouping a body's collision points (body_object_distance)


def body_object_distance(
    surface: CollisionSurface, xpos: np.ndarray, xmat: np.ndarray, track: ObjectTrack, cell: float = CELL
) -> np.ndarray:
    """(T, B) signed distance to the object of each body in surface.bodies over poses
    xpos (T, nbody, 3), xmat (T, nbody, 3, 3): exact (over the body's points) wherever it is
    negative, a lower bound where it is positive.

    Each body's points are grouped by cubes of side `cell` (body frame); a group lies in a
    ball (centre c, radius rho) and the distance is 1-Lipschitz, so d(c) - rho bounds the
    group's distance from below. Groups whose bound is negative at a frame are looked up point
    by point; the body's distance is the least over its groups.
    """
    num_frames = len(xpos)
    groups = []  # (column, body, point indices, centre, reach)
    for column, body in enumerate(surface.bodies):
        mine = np.flatnonzero(surface.body_ids == body)
        _, label = np.unique(np.floor(surface.points[mine] / cell), axis=0, return_inverse=True)
        for group in range(int(label.max()) + 1):
            members = mine[label.reshape(-1) == group]
            local = surface.points[members]
            centre = 0.5 * (local.min(axis=0) + local.max(axis=0))
            reach = float(np.max(np.linalg.norm(local - centre, axis=1) + surface.radii[members]))
            groups.append((column, body, members, centre, reach))
    centres = np.stack([body_points(xpos, xmat, body, centre[None])[:, 0] for _, body, _, centre, _ in groups], axis=1)
    frames = np.repeat(np.arange(num_frames), len(groups))
    reach = np.array([g[4] for g in groups])
    bound = track.distance_at(centres.reshape(-1, 3), frames).reshape(num_frames, len(groups)) - reach
    unrefined = np.where(bound >= 0.0, bound, np.inf)  # groups with a negative bound are refined
    out = np.full((num_frames, len(surface.bodies)), np.inf)
    for g, (column, *_) in enumerate(groups):
        np.minimum(out[:, column], unrefined[:, g], out=out[:, column])
    points, point_frames, point_columns, radii = [], [], [], []
    for g, (column, body, members, _, _) in enumerate(groups):
        rows = np.flatnonzero(bound[:, g] < 0.0)
        if len(rows):
            points.append(body_points(xpos[rows], xmat[rows], body, surface.points[members]).reshape(-1, 3))
            point_frames.append(np.repeat(rows, len(members)))
            point_columns.append(np.full(len(rows) * len(members), column))
            radii.append(np.tile(surface.radii[members], len(rows)))
    if points:
        point_frames = np.concatenate(point_frames)
        exact = track.distance_at(np.concatenate(points), point_frames) - np.concatenate(radii)
        np.minimum.at(out, (point_frames, np.concatenate(point_columns)), exact)
    return out


def hand_object_distance(hands: np.ndarray, track: ObjectTrack | None, object_points: np.ndarray) -> np.ndarray:
    """(T, H) distance of hands (T, H, 3) to the object: signed distance to the posed mesh when
    track is given, else to the nearest of object_points (T, N, 3)."""
    if track is not None:
        return track.signed_distance(hands)
    gaps = hands[:, :, None, :] - object_points[:, None, :, :]  # (T, H, N, 3)
    return np.linalg.norm(gaps, axis=-1).min(axis=-1)


@dataclass(frozen=True)
class ObjectRelation:
    """mean, max: relation error (m) over the contact hand-frames (None without any);
    error: (T, H), NaN off contact."""

    mean: float | None
    max: float | None
    error: np.ndarray


def object_relation(source_hands: np.ndarray, robot_hands: np.ndarray, contact: np.ndarray) -> ObjectRelation:
    """Relation error of robot hands (T, H, 3) against source hands (T, H, 3) on the source's
    contact hand-frames contact (T, H) bool (see the module docstring)."""
    source = np.asarray(source_hands, dtype=np.float64)
    robot = np.asarray(robot_hands, dtype=np.float64)
    contact = np.asarray(contact, dtype=bool)
    if source.shape != robot.shape or source.ndim != 3 or source.shape[-1] != 3 or contact.shape != source.shape[:2]:
        raise ValueError(
            f"source_hands, robot_hands must have one shape (T, H, 3) and contact (T, H); got"
            f" {source.shape}, {robot.shape}, {contact.shape}"
        )
    error = np.where(contact, np.linalg.norm(robot - source, axis=-1), np.nan)
    if not contact.any():
        return ObjectRelation(None, None, error)
    return ObjectRelation(float(np.nanmean(error)), float(np.nanmax(error)), error)
