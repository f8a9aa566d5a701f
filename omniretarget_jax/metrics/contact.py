"""Foot sliding and contact preservation (as in the OmniRetarget evaluation).

Foot sliding. A source foot is in contact at frame t >= 1 when its toe moved at most
contact_step horizontally in the frame at the reference rate of 30 frames/s, i.e. its
horizontal speed |s_t - s_{t-1}|_xy * f <= contact_step * 30 (0.3 m/s for 1 cm): a toe that
lifts or lands straight up or down is in contact; frame 0 has no motion and is never in
contact. The robot foot slides on a contact frame when its horizontal speed
|r_t - r_{t-1}|_xy * f exceeds slide_step * 30 (0.3 m/s for 1 cm). Over foot-frames (t, foot):

    stance_frames[foot] = #{t : source foot in contact}
    duration            = #{(t, foot) : in contact and sliding} / #{(t, foot) : in contact}
    max_speed           = max robot horizontal speed over the contact foot-frames (m/s)

Contact preservation. A source point k touches the terrain at frame t when its signed distance
is at most `distance` (10 cm for the terrain); the contact is preserved when the mapped robot
point is within `distance` too:

    preservation = #{(t, k) : both within distance} / #{(t, k) : source within distance}
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

REFERENCE_RATE = 30.0
CONTACT_STEP = 0.01
SLIDE_STEP = 0.01
CONTACT_DISTANCE = 0.10


@dataclass(frozen=True)
class FootSliding:
    """duration: sliding share of the contact foot-frames (0 when there are none);
    max_speed (m/s); stance_frames: (left, right) contact frames; sliding_frames: sliding
    foot-frames; stance: (T, 2) bool source contact; robot_speed: (T, 2) robot horizontal toe
    speed (m/s, 0 on frame 0); sliding: (T, 2) bool."""

    duration: float
    max_speed: float
    stance_frames: tuple[int, int]
    sliding_frames: int
    stance: np.ndarray
    robot_speed: np.ndarray
    sliding: np.ndarray


def _horizontal_speeds(points: np.ndarray, framerate: float) -> np.ndarray:
    """(T, F) horizontal speeds |p_t - p_{t-1}|_xy * framerate of points (T, F, 3); 0 on frame 0."""
    speed = np.linalg.norm(np.diff(points[..., :2], axis=0), axis=-1) * framerate
    return np.concatenate([np.zeros((1,) + speed.shape[1:]), speed], axis=0)


def foot_sliding(
    robot_toes: np.ndarray,
    source_toes: np.ndarray,
    framerate: float,
    contact_step: float = CONTACT_STEP,
    slide_step: float = SLIDE_STEP,
) -> FootSliding:
    """Foot sliding of robot toes (T, 2, 3) against source toes (T, 2, 3) (left, right), both
    in the robot-sized world (m), at framerate (frames/s)."""
    robot = np.asarray(robot_toes, dtype=np.float64)
    source = np.asarray(source_toes, dtype=np.float64)
    if robot.shape != source.shape or robot.ndim != 3 or robot.shape[1:] != (2, 3):
        raise ValueError(
            f"robot_toes and source_toes must both have shape (T, 2, 3), got {robot.shape} and {source.shape}"
        )
    if not framerate > 0:
        raise ValueError(f"framerate must be > 0, got {framerate}")
    stance = _horizontal_speeds(source, framerate) <= contact_step * REFERENCE_RATE
    stance[0] = False
    robot_speed = _horizontal_speeds(robot, framerate)
    sliding = stance & (robot_speed > slide_step * REFERENCE_RATE)
    contacts = int(stance.sum())
    return FootSliding(
        duration=float(sliding.sum()) / contacts if contacts else 0.0,
        max_speed=float(robot_speed[stance].max()) if contacts else 0.0,
        stance_frames=(int(stance[:, 0].sum()), int(stance[:, 1].sum())),
        sliding_frames=int(sliding.sum()),
        stance=stance,
        robot_speed=robot_speed,
        sliding=sliding,
    )


@dataclass(frozen=True)
class ContactPreservation:
    """preservation: share of the source contacts the robot keeps (None when the source has
    none); contacts: source contact point-frames; preserved: those the robot keeps;
    source_contact, robot_contact: (T, K) bool."""

    preservation: float | None
    contacts: int
    preserved: int
    source_contact: np.ndarray
    robot_contact: np.ndarray


def contact_preservation(
    source_distance: np.ndarray, robot_distance: np.ndarray, distance: float = CONTACT_DISTANCE
) -> ContactPreservation:
    """Contact preservation from signed terrain distances (T, K) of the source points and of
    their mapped robot points (m)."""
    source = np.asarray(source_distance, dtype=np.float64)
    robot = np.asarray(robot_distance, dtype=np.float64)
    if source.shape != robot.shape or source.ndim != 2:
        raise ValueError(
            f"source_distance and robot_distance must both have shape (T, K), got {source.shape} and {robot.shape}"
        )
    source_contact = source <= distance
    robot_contact = robot <= distance
    contacts = int(source_contact.sum())
    preserved = int((source_contact & robot_contact).sum())
    return ContactPreservation(
        preservation=preserved / contacts if contacts else None,
        contacts=contacts,
        preserved=preserved,
        source_contact=source_contact,
        robot_contact=robot_contact,
    )
