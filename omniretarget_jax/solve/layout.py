"""The packed point layout of a KeypointModel: its N = K + S + P tracked points are
[keypoints (K) | collision-sphere centres (S) | sole probes (P)], in kin.points (N, 3) and
km.ancestors (N, B) alike."""

from __future__ import annotations

from typing import NamedTuple

import jax

from ..robot.kinematics import KeypointModel


class PointLayout(NamedTuple):
    """An array over the N tracked points split along its first axis: keypoints (K, ...),
    spheres (S, ...), probes (P, ...)."""

    keypoints: jax.Array
    spheres: jax.Array
    probes: jax.Array


def split_points(km: KeypointModel, values) -> PointLayout:
    """values (N, ...) split as [keypoints | spheres | probes]."""
    k, s = km.num_keypoints, km.num_spheres
    return PointLayout(values[:k], values[k : k + s], values[k + s :])


def point_index(km: KeypointModel, part: str, index):
    """The packed index (into the N points) of index within part ('keypoints', 'spheres' or
    'probes')."""
    offsets = {"keypoints": 0, "spheres": km.num_keypoints, "probes": km.num_keypoints + km.num_spheres}
    return offsets[part] + index
