"""The clip solver: lax.scan over frames, each warm-started from the previous solution (the
first from the initial guess, with more iterations and no smoothness term); vmap over clips;
one jit per padded shape (every setting is traced, so none recompiles).

Every device solve runs at least MIN_LANES clips side by side: XLA compiles a batch of one
into a differently ordered (unbatched) program, whose float32 round-off sends the damped
Gauss-Newton iterations down slightly different paths (up to 2e-3 rad over a 10 s clip). With
two or more lanes the arithmetic of a lane does not depend on the batch size, so one clip
alone, in a batch or streamed frame by frame gives the same numbers.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..robot.kinematics import KeypointModel
from .frame import solve_frame
from .problem import ClipProblem, SolverParams


def solve_clip(km: KeypointModel, params: SolverParams, problem: ClipProblem) -> tuple[jax.Array, dict]:
    """Configurations (T, nq) and per-frame diagnostics (each (T,)) for one clip.

    Padded frames (valid False) repeat the previous configuration and report zero energy.
    """
    num_frames = problem.targets.shape[0]
    first = jnp.arange(num_frames) == 0
    iterations = jnp.where(first, params.first_frame_iterations, params.iterations)
    smoothness = jnp.where(first, 0.0, params.smoothness).astype(problem.q_init.dtype)

    def body(q_prev, frame):
        targets, laplacian_sqrt, base_quat_target, valid, frame_iterations, frame_smoothness = frame
        q, diag = solve_frame(
            km, params, targets, laplacian_sqrt, base_quat_target, q_prev, q_prev,
            frame_smoothness, jnp.where(valid, frame_iterations, 0),
        )
        diag = {k: jnp.where(valid, v, jnp.zeros_like(v)) for k, v in diag.items()}
        return q, (q, diag)

    frames = (
        problem.targets,
        problem.laplacian_sqrt,
        problem.base_quat_target,
        problem.valid,
        iterations,
        smoothness,
    )
    _, (trajectory, diagnostics) = jax.lax.scan(body, problem.q_init, frames)
    return trajectory, diagnostics


MIN_LANES = 2


@jax.jit
def solve_clips(km: KeypointModel, params: SolverParams, problems: ClipProblem):
    """solve_clip over a leading batch axis of problems: (B, T, nq) and (B, T) diagnostics."""
    return jax.vmap(lambda p: solve_clip(km, params, p))(problems)


@jax.jit
def solve_frames(km: KeypointModel, params: SolverParams, targets, laplacian_sqrt, base_quat_target, q_start, q_prev, smoothness, iterations):
    """solve_frame over a leading lane axis of the per-frame arrays (for streaming)."""
    return jax.vmap(solve_frame, in_axes=(None, None, 0, 0, 0, 0, 0, None, None))(
        km, params, targets, laplacian_sqrt, base_quat_target, q_start, q_prev, smoothness, iterations
    )
