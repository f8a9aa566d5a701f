"""Tracking error and interaction-mesh energy of mapped robot points P (T, K, 3) against the
scaled, grounded source targets S (T, K, 3).

    error[t, k] = |P[t, k] - S[t, k]|                       (m)
    mean = mean over (t, k) of error,  max = max over (t, k) of error
    energy[t]   = |C_t (P_t - S_t)|^2                        (mesh.laplacian_energy)

C_t (K, K) is the square root of the frame's Laplacian energy matrix L_K^T W L_K, so energy[t]
is the interaction-mesh (Laplacian) term sum_i w_i |delta_i(robot) - delta_i(source)|^2 of the
frame's mesh (mesh.py); the solver's smoothness and prior terms are not part of it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..mesh import laplacian_energy


@dataclass(frozen=True)
class Tracking:
    """mean, max (m); per_point: (K,) mean error per mapped point; error: (T, K)."""

    mean: float
    max: float
    per_point: np.ndarray
    error: np.ndarray


def tracking_error(points: np.ndarray, targets: np.ndarray) -> Tracking:
    """Tracking figures of robot points against targets, both (T, K, 3). The arrays are made
    C-contiguous first: numpy's sums depend on the memory layout, and the same figures must come
    out of a process that received the targets pickled (contiguous) and of one that holds them
    as prepared (a fancy-indexed view)."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    targets = np.ascontiguousarray(targets, dtype=np.float64)
    if points.shape != targets.shape or points.ndim != 3 or points.shape[-1] != 3:
        raise ValueError(f"points and targets must both have shape (T, K, 3), got {points.shape} and {targets.shape}")
    error = np.linalg.norm(points - targets, axis=-1)
    return Tracking(float(error.mean()), float(error.max()), error.mean(axis=0), error)


def interaction_energy(laplacian_sqrt: np.ndarray, points: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """(T,) interaction-mesh energy per frame from C (T, K, K), points and targets (T, K, 3)."""
    c = np.asarray(laplacian_sqrt, dtype=np.float64)
    points, targets = np.asarray(points, dtype=np.float64), np.asarray(targets, dtype=np.float64)
    if c.ndim != 3 or c.shape[:2] != points.shape[:2] or c.shape[2] != points.shape[1] or points.shape != targets.shape:
        raise ValueError(
            f"laplacian_sqrt (T, K, K) and points, targets (T, K, 3) expected, got {c.shape}, {points.shape}, {targets.shape}"
        )
    return laplacian_energy(c, points, targets)
