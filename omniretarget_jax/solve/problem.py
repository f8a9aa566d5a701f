"""The fixed-shape arrays that the device solver consumes (pytrees).

Shapes: T frames (padded), K mapped points, DOF joints, nq = 7 + DOF.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import jax
import numpy as np


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class ClipProblem:
    """One clip, prepared on the host.

    targets:          (T, K, 3) scaled, grounded source keypoints S.
    laplacian_sqrt:   (T, K, K) C with |C (P - S)|^2 the interaction-mesh energy (mesh.py).
    base_quat_target: (T, 4) wxyz base orientation estimated from the source pelvis, hips, spine.
    valid:            (T,) bool, False on padded frames.
    q_init:           (nq,) first-frame initial guess.
    """

    targets: jax.Array | np.ndarray
    laplacian_sqrt: jax.Array | np.ndarray
    base_quat_target: jax.Array | np.ndarray
    valid: jax.Array | np.ndarray
    q_init: jax.Array | np.ndarray

    @property
    def num_frames(self) -> int:
        return self.targets.shape[-3]


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class SolverWeights:
    """Energy weights, traced (changing them does not recompile).

    smoothness:  w_s in w_s |q - q_prev|^2 (tangent space).
    orientation: w_o in w_o |log(R_base R_target^T)|^2.
    joint_prior: (DOF,) w_j in sum_j w_j theta_j^2 (the waist priors).
    """

    smoothness: jax.Array | float
    orientation: jax.Array | float
    joint_prior: jax.Array | np.ndarray


@dataclass(frozen=True)
class SolverConfig:
    """Solver settings; defaults are the reference's (shared/METHOD.md section 1).

    laplacian_weight is w_i for every interaction-mesh vertex; joint_prior_weights maps joint
    names to prior weights toward 0 (names absent from the robot are ignored).
    """

    laplacian_weight: float = 10.0
    smoothness_weight: float = 0.2
    orientation_weight: float = 1.0
    joint_prior_weights: dict = field(
        default_factory=lambda: {"waist_yaw_joint": 0.2, "waist_roll_joint": 0.2}
    )
    iterations: int = 6
    first_frame_iterations: int = 50
    max_step: float = 0.2
    damping: float = 1e-4
    ground_grid_size: int = 10
    ground_grid_margin: float = 0.5
    framerate: float = 30.0
