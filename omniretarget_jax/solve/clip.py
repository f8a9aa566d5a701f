"""The clip solver: lax.scan over frames, each warm-started from the previous frame's state
(the first from the initial guess, with more iterations and no smoothness term), each frame
solved for every clip of the batch at once (vmap over lanes inside the scan); one jit per
padded shape (every setting is traced, so none recompiles).

Every device solve runs at least MIN_LANES clips side by side: XLA compiles a batch of one
into a differently ordered (unbatched) program, whose float32 round-off sends the damped
Gauss-Newton iterations down slightly different paths (up to 2e-3 rad over a 10 s clip). With
two or more lanes the arithmetic of a lane does not depend on the batch size, so one clip
alone or in a batch gives the same numbers; streamed frame by frame (solve_frames, its own
program, the same solve_lanes) it gives the same on flat ground; with a moving object XLA orders
the float32 arithmetic of the two programs differently, and the damped steps amplify it (the
G1's 60-frame carry-box clip: within 2.4e-4 rad over its first 8 frames, 0.063 rad at most).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from ..robot.kinematics import KeypointModel
from .frame import FrameData, FrameState, initial_state, solve_frame
from .problem import ClipProblem, Scene, SolverParams

MIN_LANES = 2


def pass_frames(num_frames: int) -> jax.Array:
    """The frame (num_frames + 1,) solved by each pass of solve_clips: the first frame twice
    (from the initial guess, then from that solution), then every other once."""
    return jnp.concatenate([jnp.zeros(1, jnp.int32), jnp.arange(num_frames, dtype=jnp.int32)])


def clip_frames(problem: ClipProblem) -> FrameData:
    """The FrameData of every frame (T, ...) of a problem: no stance on frame 0 (no frame before
    it to stick to)."""
    objects = problem.object
    stance = problem.stance * (jnp.arange(problem.targets.shape[-3]) > 0)[:, None]
    return FrameData(
        problem.targets,
        problem.frame_laplacian_sqrt(),
        problem.base_quat_target,
        stance,
        None if objects is None else objects.pose,
    )


def frame_settings(params: SolverParams, num_frames: int, dtype):
    """Per-pass (smoothness weight, iterations) of the num_frames + 1 passes of solve_clips (the
    first frame twice): no smoothness on the first frame's passes, first_frame_iterations on
    its first, params.iterations on every other."""
    first = jnp.arange(num_frames + 1) <= 1
    iterations = jnp.where(jnp.arange(num_frames + 1) == 0, params.first_frame_iterations, params.iterations)
    smoothness = jnp.where(first, 0.0, params.smoothness).astype(dtype)
    return smoothness, iterations


@jax.jit
def solve_clips(km: KeypointModel, params: SolverParams, scene: Scene, problems: ClipProblem):
    """Configurations (B, T, nq) and per-frame diagnostics (each (B, T)) of B clips (problems
    with a leading lane axis), solved side by side: one scan over the passes, each pass
    solve_frame over the lanes (vmap inside the scan: the frame's program is traced and batched
    once).

    Padded frames (valid False) repeat the previous configuration and report zeros. The first
    frame is solved twice: from the initial guess, then from that solution with the constraint
    candidates chosen there, since the first pass can move far from the guess, to spheres that
    were not candidates there (docs/HISTORY.md). Its diagnostics: energy_initial of the first
    pass, accepted of both, the rest of the second.
    """
    objects = problems.object
    scene = Scene(grid=scene.grid, scale=problems.terrain_scale, object_grid=None if objects is None else objects.grid)
    axes = Scene(grid=None, scale=0, object_grid=None if objects is None else 0)  # per lane: scale, object grid
    num_frames = problems.targets.shape[1]
    smoothness, iterations = frame_settings(params, num_frames, problems.q_init.dtype)

    def body(states: FrameState, inputs):
        frames, valid, pass_smoothness, pass_iterations = inputs  # frames and valid (B, ...)
        new_states, diag = solve_lanes(
            km, params, scene, axes, frames, states, pass_smoothness, jnp.where(valid, pass_iterations, 0)
        )
        diag = {k: jnp.where(valid, v, jnp.zeros_like(v)) for k, v in diag.items()}
        return new_states, (new_states.q, diag)

    passes = pass_frames(num_frames)
    lanes_last = lambda a: jnp.swapaxes(a[:, passes], 0, 1)  # noqa: E731 - (B, T, ...) -> (P, B, ...)
    frames = jax.tree.map(lanes_last, jax.vmap(clip_frames)(problems))
    inputs = (frames, lanes_last(problems.valid), smoothness, iterations)
    first_pose = None if objects is None else jax.tree.map(lambda a: a[:, 0], objects.pose)
    start = jax.vmap(initial_state, in_axes=(None, axes, 0, 0))(km, scene, problems.q_init, first_pose)
    _, (trajectory, diagnostics) = jax.lax.scan(body, start, inputs)
    trajectory, diagnostics = jax.tree.map(lambda a: jnp.swapaxes(a, 0, 1), (trajectory, diagnostics))  # (B, P, ...)
    first, diagnostics = jax.tree.map(lambda a: a[:, 0], diagnostics), jax.tree.map(lambda a: a[:, 1:], diagnostics)
    diagnostics["energy_initial"] = diagnostics["energy_initial"].at[:, 0].set(first["energy_initial"])
    diagnostics["accepted"] = diagnostics["accepted"].at[:, 0].add(first["accepted"])
    return trajectory[:, 1:], diagnostics


def solve_lanes(km, params, scene: Scene, axes: Scene, frames: FrameData, states: FrameState, smoothness, iterations):
    """solve_frame over a leading lane axis (B) of frames, states and iterations (B,), the
    scene's fields with a lane axis where axes says 0: one frame of every lane, as solve_clips'
    scan and solve_frames' stream solve it."""
    return jax.vmap(solve_frame, in_axes=(None, None, axes, 0, 0, None, 0))(
        km, params, scene, frames, states, smoothness, iterations
    )


def lane_axes(scene: Scene) -> Scene:
    """vmap axes of a streamed scene: the moving object's grid has the lane axis, the terrain
    grid and scale do not."""
    return Scene(grid=None, scale=None, object_grid=None if scene.object_grid is None else 0)


@functools.partial(jax.jit, static_argnums=0)
def solve_frames(structure, leaves: list, frames: FrameData, states: FrameState, smoothness, iterations):
    """solve_lanes of one frame of each lane (for streaming; iterations (B,)), for (km, params,
    scene) = jax.tree.unflatten(structure, leaves): the caller flattens them once per clip,
    since flattening the robot's pytrees at every call costs milliseconds a frame. A moving
    object's grid (scene.object_grid) has the lane axis too, as in solve_clips, so that both
    run the same arithmetic."""
    km, params, scene = jax.tree.unflatten(structure, leaves)
    return solve_lanes(km, params, scene, lane_axes(scene), frames, states, smoothness, iterations)


@jax.jit
def initial_states(km: KeypointModel, scene: Scene, q_init: jax.Array, object_pose=None) -> FrameState:
    """initial_state over a leading lane axis of q_init (B, nq), of object_pose and of the
    moving object's grid (as in solve_frames)."""
    return jax.vmap(initial_state, in_axes=(None, lane_axes(scene), 0, 0))(km, scene, q_init, object_pose)
