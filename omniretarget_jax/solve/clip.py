"""The clip solver: the first frame from the initial guess, then lax.scan over frames, each
warm-started from the previous solution; vmap over clips; one jit per padded shape.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp

from ..robot.kinematics import KeypointModel
from .frame import solve_frame
from .problem import ClipProblem, SolverWeights

STATIC = ("iterations", "first_frame_iterations", "max_step", "damping")


def solve_clip(
    km: KeypointModel,
    weights: SolverWeights,
    problem: ClipProblem,
    *,
    iterations: int,
    first_frame_iterations: int,
    max_step: float,
    damping: float,
) -> tuple[jax.Array, dict]:
    """Configurations (T, nq) and per-frame diagnostics (each (T,)) for one clip.

    Padded frames (valid False) repeat the previous configuration and report zero energy.
    """
    frame_solver = partial(
        solve_frame, km, weights, max_step=max_step, damping=damping
    )
    q0, diag0 = frame_solver(
        problem.targets[0],
        problem.laplacian_sqrt[0],
        problem.base_quat_target[0],
        problem.q_init,
        problem.q_init,
        jnp.zeros(()),
        iterations=first_frame_iterations,
    )

    def body(q_prev, frame):
        targets, laplacian_sqrt, base_quat_target, valid = frame

        def solved(q_prev):
            return frame_solver(
                targets, laplacian_sqrt, base_quat_target, q_prev, q_prev,
                jnp.asarray(weights.smoothness, q_prev.dtype), iterations=iterations,
            )

        def skipped(q_prev):
            zero = jnp.zeros((), q_prev.dtype)
            return q_prev, {"energy_initial": zero, "energy": zero, "accepted": jnp.int32(0)}

        q, diag = jax.lax.cond(valid, solved, skipped, q_prev)
        return q, (q, diag)

    frames = (
        problem.targets[1:],
        problem.laplacian_sqrt[1:],
        problem.base_quat_target[1:],
        problem.valid[1:],
    )
    _, (qs, diags) = jax.lax.scan(body, q0, frames)
    trajectory = jnp.concatenate([q0[None], qs], axis=0)
    diagnostics = jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), diag0, diags)
    return trajectory, diagnostics


solve_clip_jit = jax.jit(solve_clip, static_argnames=STATIC)


@partial(jax.jit, static_argnames=STATIC)
def solve_clips(km: KeypointModel, weights: SolverWeights, problems: ClipProblem, **static):
    """solve_clip over a leading batch axis of problems: (B, T, nq) and (B, T) diagnostics."""
    return jax.vmap(lambda p: solve_clip(km, weights, p, **static))(problems)
