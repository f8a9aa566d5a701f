"""Padded clip lengths, so that clips of different lengths reuse a few compiled programs."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ..scene.sdf import SdfGrid
from .problem import ClipProblem, ObjectPose, ObjectProblem

MIN_BUCKET = 64


def bucket_length(num_frames: int) -> int:
    """Smallest bucket >= num_frames: 64, then four sizes per octave (80, 96, 112, 128, 160...).

    Padding wastes at most 25% of a clip's frames.
    """
    if num_frames <= MIN_BUCKET:
        return MIN_BUCKET
    octave = 1 << (int(num_frames - 1).bit_length() - 1)  # largest power of two < num_frames
    step = max(octave // 4, 1)
    return int(-(-num_frames // step) * step)


def pad_problem(problem: ClipProblem, length: int) -> ClipProblem:
    """Pad the frame axis to length by repeating the last frame, marked invalid."""
    num_frames = problem.num_frames
    if length < num_frames:
        raise ValueError(f"cannot pad {num_frames} frames to {length}")

    def pad(array):
        array = np.asarray(array)
        tail = np.repeat(array[-1:], length - num_frames, axis=0)
        return np.concatenate([array, tail], axis=0)

    return ClipProblem(
        targets=pad(problem.targets),
        laplacian_sqrt=pad(problem.laplacian_sqrt),
        base_quat_target=pad(problem.base_quat_target),
        stance=pad(problem.stance),
        valid=np.concatenate([np.asarray(problem.valid), np.zeros(length - num_frames, bool)]),
        q_init=np.asarray(problem.q_init),
        terrain_scale=np.asarray(problem.terrain_scale),
        object=None if problem.object is None else dataclasses.replace(
            problem.object, pose=jax.tree.map(pad, problem.object.pose)
        ),
    )


def stack_problems(problems: list[ClipProblem]) -> ClipProblem:
    """Stack equally padded problems along a new leading batch axis."""
    return jax.tree.map(lambda *arrays: np.stack(arrays), *problems)


def host_array(array) -> np.ndarray:
    """array as the device holds it: floating as float32, other dtypes as they are."""
    array = np.asarray(array)
    return array.astype(np.float32) if array.dtype.kind == "f" else array


def to_device(problem: ClipProblem) -> ClipProblem:
    """The problem on the device: floating arrays as float32, masks boolean."""
    return jax.tree.map(lambda array: jnp.asarray(host_array(array)), problem)


def stack_on_device(problems: list[ClipProblem], length: int, batch: int, sharding=None) -> ClipProblem:
    """`batch` problems padded to `length` frames and stacked on a leading axis, on the device
    (to_device(stack_problems([pad_problem(p, length) ...]))): floating arrays float32, masks
    boolean; rows past len(problems) repeat the first problem (filler lanes).

    Each clip is cast once into freshly allocated stacked arrays (not padded, stacked and
    cast in three copies); sharding: where jax.device_put puts them (None: the default device).
    """
    rows = list(problems) + [problems[0]] * (batch - len(problems))

    def stacked(*arrays, frames: bool = False):
        first = np.asarray(arrays[0])
        shape = (length, *first.shape[1:]) if frames else first.shape
        out = np.empty((batch, *shape), np.float32 if first.dtype.kind == "f" else first.dtype)
        for row, array in enumerate(arrays):
            if frames:
                num_frames = len(array)
                out[row, :num_frames] = array
                out[row, num_frames:] = array[-1]
            else:
                out[row] = array
        return out

    def framed(*arrays):
        return stacked(*arrays, frames=True)

    valid = np.zeros((batch, length), bool)
    for row, problem in enumerate(rows):
        valid[row, : problem.num_frames] = problem.valid
    objects = [p.object for p in rows]
    stacked_problem = ClipProblem(
        targets=framed(*(p.targets for p in rows)),
        laplacian_sqrt=framed(*(p.laplacian_sqrt for p in rows)),
        base_quat_target=framed(*(p.base_quat_target for p in rows)),
        stance=framed(*(p.stance for p in rows)),
        valid=valid,
        q_init=stacked(*(p.q_init for p in rows)),
        terrain_scale=stacked(*(p.terrain_scale for p in rows)),
        object=None if objects[0] is None else ObjectProblem(
            grid=jax.tree.map(stacked, *(o.grid for o in objects)),
            pose=jax.tree.map(framed, *(o.pose for o in objects)),
        ),
    )
    return jax.device_put(stacked_problem, sharding)


def problem_spec(
    lanes: int, length: int, num_keypoints: int, nq: int, object_grid_nodes: int | None = None
) -> ClipProblem:
    """The shapes and dtypes (jax.ShapeDtypeStructs) of `lanes` problems of `length` frames as
    stack_on_device puts them on the device, for K = num_keypoints, nq; object_grid_nodes: the
    n of an object's (n, n, n) grid, None without an object. What a program is compiled for
    before its clips are prepared."""

    def spec(*dims, dtype=jnp.float32):
        return jax.ShapeDtypeStruct((lanes, *dims), dtype)

    objects = None
    if object_grid_nodes is not None:
        n = object_grid_nodes
        objects = ObjectProblem(
            grid=SdfGrid(origin=spec(3), spacing=spec(), values=spec(n, n, n)),
            pose=ObjectPose(rotation=spec(length, 3, 3), translation=spec(length, 3), scale=spec(length)),
        )
    return ClipProblem(
        targets=spec(length, num_keypoints, 3),
        laplacian_sqrt=spec(length, num_keypoints, num_keypoints),
        base_quat_target=spec(length, 4),
        stance=spec(length, 2),
        valid=spec(length, dtype=jnp.bool_),
        q_init=spec(nq),
        terrain_scale=spec(),
        object=objects,
    )


def problem_spec_like(problem: ClipProblem, lanes: int, length: int) -> ClipProblem:
    """problem_spec of `lanes` problems like `problem` padded to `length` frames."""
    nodes = None if problem.object is None else int(np.shape(problem.object.grid.values)[0])
    return problem_spec(lanes, length, int(np.shape(problem.targets)[1]), int(np.shape(problem.q_init)[-1]), nodes)
