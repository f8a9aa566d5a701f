"""The fixed-shape arrays that the device solver consumes (pytrees).

Shapes: T frames (padded), K mapped points, DOF joints, nq = 7 + DOF.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from ..pytrees import pytree_dataclass
from ..settings import Resolver, SolveSettings

if TYPE_CHECKING:
    import jax


@pytree_dataclass
@dataclass(frozen=True)
class ObjectPose:
    """A moving object's pose: rotation R (..., 3, 3), translation p (..., 3), scale c (...,);
    a point v of the object frame lies at c R v + p (scene/objects.py)."""

    rotation: jax.Array | np.ndarray
    translation: jax.Array | np.ndarray
    scale: jax.Array | np.ndarray


@pytree_dataclass
@dataclass(frozen=True)
class ObjectProblem:
    """A clip's moving object for the non-penetration constraint: grid, the SdfGrid of its
    mesh in its own frame (scene.objects.object_grid, N x N x N nodes), and pose, its
    ObjectPose per frame ((T, 3, 3), (T, 3), (T,)). A point x is at the signed distance
    d_t(x) = c_t sdf(R_t^T (x - p_t) / c_t) from the object at frame t."""

    grid: object = field(metadata={"frames": "clip"})
    pose: ObjectPose = field(metadata={"frames": "repeat"})


@pytree_dataclass
@dataclass(frozen=True)
class ClipProblem:
    """One clip, prepared on the host.

    targets:          (T, K, 3) scaled, grounded source keypoints S.
    laplacian_sqrt:   (B, K, K) C with |C (P - S)|^2 the interaction-mesh energy (mesh.py), one
                      per topology block: frame t's is laplacian_sqrt[t // topology_interval],
                      B = ceil(T / topology_interval) (frame_laplacian_sqrt gives (T, K, K)).
    base_quat_target: (T, 4) wxyz base orientation estimated from the source pelvis, hips, spine.
    stance:           (T, 2) 1.0 where the source's left / right foot is in stance: its toe
                      moved at most stance_speed / framerate horizontally since the frame
                      before (prepare.stance_flags); 0.0 elsewhere and on frame 0.
    valid:            (T,) bool, False on padded frames.
    q_init:           (nq,) first-frame initial guess.
    terrain_scale:    () the factor s the scene's terrain is scaled by about the origin for
                      this clip (1.0 unless terrain scaling is on; flat ground ignores it).
    object:           the clip's ObjectProblem (robot-object non-penetration), or None.
    topology_interval: frames per topology block (static: part of the compiled program's shape).

    Each field's metadata "frames" says whether it has the frame axis (frame_rules): padding,
    stacking and the compiled shapes (solve/buckets.py) follow it, field by field nowhere else.
    """

    targets: jax.Array | np.ndarray = field(metadata={"frames": "repeat"})
    laplacian_sqrt: jax.Array | np.ndarray = field(metadata={"frames": "blocks"})
    base_quat_target: jax.Array | np.ndarray = field(metadata={"frames": "repeat"})
    stance: jax.Array | np.ndarray = field(metadata={"frames": "repeat"})
    valid: jax.Array | np.ndarray = field(metadata={"frames": "invalid"})
    q_init: jax.Array | np.ndarray = field(metadata={"frames": "clip"})
    terrain_scale: jax.Array | np.ndarray = field(metadata={"frames": "clip"})
    object: ObjectProblem | None = None
    topology_interval: int = field(default=1, metadata={"static": True})

    @property
    def num_frames(self) -> int:
        return self.targets.shape[-3]

    def frame_laplacian_sqrt(self):
        """Each frame's C (T, K, K) (numpy or jax, as laplacian_sqrt is)."""
        return frame_blocks(self.laplacian_sqrt, self.topology_interval, self.num_frames)


def frame_blocks(blocks, interval: int, num_frames: int):
    """Per-frame rows (T, ...) of per-block rows blocks (B, ...): frame t gets blocks[t // interval]."""
    index = np.arange(num_frames) // interval
    return blocks[index]


def padded_length(rule: str, num_frames: int, interval: int) -> int:
    """The leading-axis length of a leaf whose frame rule is `rule` (frame_rules) in a problem
    of num_frames frames: ceil(num_frames / interval) blocks for "blocks", num_frames for the
    other per-frame rules."""
    return -(-num_frames // interval) if rule == "blocks" else num_frames


def frame_rules(tree):
    """The pytree of tree (a ClipProblem) with each leaf replaced by how it is padded along
    the frame axis, from its field's metadata "frames": "repeat" (per frame, padded with its
    last frame), "blocks" (per topology block, padded with its last block: padded_length),
    "invalid" (per frame, padded with False) or "clip" (no frame axis). A field without the key
    holds a dataclass whose fields state theirs (ClipProblem.object); static fields are kept.
    Without JAX (device_rows.map_leaves, the walk that the worker processes use too)."""
    from .device_rows import map_leaves  # device_rows builds on this module

    return map_leaves(lambda rule, _: rule, tree)


@pytree_dataclass
@dataclass(frozen=True)
class SolverParams:
    """Energy weights and iteration settings, all traced: changing them does not recompile.

    smoothness:  w_s in w_s |q - q_prev|^2 (tangent space; 0 on the first frame).
    orientation: w_o in w_o |log(R_base R_target^T)|^2.
    joint_prior: (DOF,) w_j in sum_j w_j (theta_j - c_j)^2 (the waist priors and the untracked
    joints' prior); joint_prior_center: (DOF,) c_j, the default pose's joint angles.
    max_step:    bound on |dq| per iteration.
    damping:     smallest Levenberg-Marquardt damping lambda.
    iterations, first_frame_iterations: Gauss-Newton iterations per frame.
    use_penetration, use_sticking, use_self_collision: 1.0 switches a constraint family on.
    penetration_tolerance, object_penetration_tolerance, sticking_tolerance,
    sticking_contact_distance, self_collision_tolerance: metres.
    constraint_penalty: rho of the augmented Lagrangian.
    multiplier_interval: the multipliers are updated every this many iterations within a
    frame, and after its last iteration (SolveSettings: 3, so after the third and the sixth).
    """

    smoothness: jax.Array
    orientation: jax.Array
    joint_prior: jax.Array
    joint_prior_center: jax.Array
    max_step: jax.Array
    damping: jax.Array
    iterations: jax.Array
    first_frame_iterations: jax.Array
    use_penetration: jax.Array
    use_sticking: jax.Array
    use_self_collision: jax.Array
    penetration_tolerance: jax.Array
    object_penetration_tolerance: jax.Array
    sticking_tolerance: jax.Array
    sticking_contact_distance: jax.Array
    self_collision_tolerance: jax.Array
    constraint_penalty: jax.Array
    multiplier_interval: jax.Array


@pytree_dataclass
@dataclass(frozen=True)
class Scene:
    """What the robot stands on, on the device: grid None for flat ground at z = 0, else the
    SdfGrid of the unscaled scene.Terrain (Terrain.whole), looked up as the terrain scaled by
    scale about the origin (scene.terrain.grid_lookup): one grid, so one compiled program, serves
    every clip on a terrain whatever its scale. solve_clips sets scale from each clip's
    ClipProblem.terrain_scale, and object_grid (the SdfGrid of a moving object in its own
    frame, or None) from its ClipProblem.object."""

    grid: object = None
    scale: jax.Array | np.ndarray = np.float32(1.0)
    object_grid: object = None


def solver_params(
    settings: SolveSettings,
    joint_names: tuple[str, ...],
    untracked_joints: tuple[str, ...] = (),
    neutral_joints: np.ndarray | None = None,
) -> SolverParams:
    """SolverParams (float32, int32) for a robot with these joints from its SolveSettings;
    untracked_joints get settings.untracked_joint_prior_weight; neutral_joints: (DOF,) the
    prior's centre (default 0). TypeError for settings of another type."""
    if not isinstance(settings, SolveSettings):
        raise TypeError(f"solver_params takes SolveSettings, got {type(settings).__name__}")
    hard = settings.penetration_resolver is Resolver.HARD_CONSTRAINT
    prior = np.zeros(len(joint_names), np.float32)
    for name, w in settings.joint_prior_weights.items():
        if name in joint_names:
            prior[joint_names.index(name)] = float(w)
    for name in untracked_joints:
        k = joint_names.index(name)
        prior[k] = max(prior[k], float(settings.untracked_joint_prior_weight))
    center = np.zeros(len(joint_names)) if neutral_joints is None else np.asarray(neutral_joints)
    return SolverParams(
        smoothness=np.float32(settings.smoothness_weight),
        orientation=np.float32(settings.orientation_weight),
        joint_prior=prior,
        joint_prior_center=center.astype(np.float32),
        max_step=np.float32(settings.max_step),
        damping=np.float32(settings.damping),
        iterations=np.int32(settings.iterations),
        first_frame_iterations=np.int32(settings.first_frame_iterations),
        use_penetration=np.float32(hard),
        use_sticking=np.float32(hard and settings.foot_sticking),
        use_self_collision=np.float32(hard and settings.self_collision),
        penetration_tolerance=np.float32(settings.penetration_tolerance),
        object_penetration_tolerance=np.float32(settings.object_penetration_tolerance),
        sticking_tolerance=np.float32(settings.sticking_tolerance),
        sticking_contact_distance=np.float32(settings.sticking_contact_distance),
        self_collision_tolerance=np.float32(settings.self_collision_tolerance),
        constraint_penalty=np.float32(settings.constraint_penalty),
        multiplier_interval=np.int32(settings.multiplier_interval),
    )
