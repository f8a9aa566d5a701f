"""Rotations in JAX: unit quaternions wxyz, rotation vectors and matrices, batch-polymorphic.

exp: rotation vector w (..., 3) -> quaternion (cos(|w|/2), sin(|w|/2) w/|w|);
log: its inverse, with the angle in [0, pi].
"""

from __future__ import annotations

import jax.numpy as jnp


def quat_multiply(a, b):
    """Hamilton product a * b of quaternions (..., 4) wxyz."""
    aw, ax, ay, az = jnp.moveaxis(a, -1, 0)
    bw, bx, by, bz = jnp.moveaxis(b, -1, 0)
    return jnp.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_to_matrix(q):
    """Rotation matrices (..., 3, 3) of unit quaternions (..., 4) wxyz."""
    w, x, y, z = jnp.moveaxis(q, -1, 0)
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return jnp.stack([jnp.stack(row, axis=-1) for row in rows], axis=-2)


def quat_conjugate(q):
    """Inverse of a unit quaternion (..., 4)."""
    return q * jnp.array([1.0, -1.0, -1.0, -1.0])


def quat_exp(w):
    """Quaternion (..., 4) of the rotation vector w (..., 3); smooth at w = 0."""
    angle_sq = jnp.sum(w * w, axis=-1, keepdims=True)
    safe = angle_sq > 1e-12
    angle = jnp.sqrt(jnp.where(safe, angle_sq, 1.0))
    half_sinc = jnp.where(safe, jnp.sin(0.5 * angle) / angle, 0.5 - angle_sq / 48.0)
    cos_half = jnp.where(safe, jnp.cos(0.5 * angle), 1.0 - angle_sq / 8.0)
    return jnp.concatenate([cos_half, half_sinc * w], axis=-1)


def quat_log(q):
    """Rotation vector (..., 3) of the unit quaternion q (..., 4), angle in [0, pi]."""
    q = jnp.where(q[..., :1] < 0, -q, q)
    vec = q[..., 1:]
    sin_half = jnp.linalg.norm(vec, axis=-1, keepdims=True)
    safe = sin_half > 1e-9
    angle = 2.0 * jnp.arctan2(sin_half, q[..., :1])
    scale = jnp.where(safe, angle / jnp.where(safe, sin_half, 1.0), 2.0 / q[..., :1])
    return scale * vec


def quat_normalize(q):
    """q / |q| for quaternions (..., 4)."""
    return q / jnp.linalg.norm(q, axis=-1, keepdims=True)
