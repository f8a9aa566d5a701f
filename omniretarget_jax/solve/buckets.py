"""Padded clip lengths, so that clips of different lengths reuse a few compiled programs."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..scene.sdf import SdfGrid
from .problem import ClipProblem, ObjectPose, ObjectProblem, frame_rules, padded_length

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


def _padded(array, rule: str, length: int, out=None) -> np.ndarray:
    """array padded along its leading axis to length (problem.padded_length of the rule) by its
    frame rule (problem.frame_rules): "repeat" and "blocks" its last row, "invalid" False; a
    "clip" array as it is. Written into out (an array of the padded shape) when given."""
    array = np.asarray(array)
    if rule == "clip":
        shape = array.shape
    elif len(array) > length:
        raise ValueError(f"cannot pad {len(array)} frames to {length}")
    else:
        shape = (length, *array.shape[1:])
    if out is None:
        out = np.empty(shape, array.dtype)
    if rule == "clip":
        out[...] = array
    else:
        out[: len(array)] = array
        out[len(array) :] = False if rule == "invalid" else array[-1]
    return out


def pad_problem(problem: ClipProblem, length: int) -> ClipProblem:
    """Pad the frame axis to length by repeating the last frame, marked invalid."""
    if length < problem.num_frames:
        raise ValueError(f"cannot pad {problem.num_frames} frames to {length}")
    interval = problem.topology_interval
    return jax.tree.map(
        lambda rule, array: _padded(array, rule, padded_length(rule, length, interval)), frame_rules(problem), problem
    )


def stack_problems(problems: list[ClipProblem]) -> ClipProblem:
    """Stack equally padded problems along a new leading batch axis."""
    return jax.tree.map(lambda *arrays: np.stack(arrays), *problems)


def host_array(array) -> np.ndarray:
    """array as the device holds it: floating as float32, other dtypes as they are."""
    array = np.asarray(array)
    return array.astype(np.float32) if array.dtype.kind == "f" else array


def device_dtype(dtype) -> np.dtype:
    """The dtype that an array of dtype has on the device: float32 for floating."""
    return np.dtype(np.float32) if np.dtype(dtype).kind == "f" else np.dtype(dtype)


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
    spec = problem_spec_like(rows[0], batch, length)

    def stacked(spec, rule, *arrays):
        out = np.empty(spec.shape, spec.dtype)
        for row, array in enumerate(arrays):
            _padded(array, rule, 0 if rule == "clip" else spec.shape[1], out[row, ...])
        return out

    return jax.device_put(jax.tree.map(stacked, spec, frame_rules(rows[0]), *rows), sharding)


def problem_spec(
    lanes: int,
    length: int,
    num_keypoints: int,
    nq: int,
    object_grid_nodes: int | None = None,
    topology_interval: int = 1,
) -> ClipProblem:
    """The shapes and dtypes (jax.ShapeDtypeStructs) of `lanes` problems of `length` frames as
    stack_on_device puts them on the device, for K = num_keypoints, nq; object_grid_nodes: the
    n of an object's (n, n, n) grid, None without an object; topology_interval: frames per
    block of laplacian_sqrt. What a program is compiled for before its clips are prepared."""
    objects = None
    if object_grid_nodes is not None:
        n = object_grid_nodes
        objects = ObjectProblem(
            grid=SdfGrid(origin=np.zeros(3), spacing=np.zeros(()), values=np.zeros((n, n, n))),
            pose=ObjectPose(rotation=np.zeros((1, 3, 3)), translation=np.zeros((1, 3)), scale=np.zeros(1)),
        )
    one_frame = ClipProblem(
        targets=np.zeros((1, num_keypoints, 3)),
        laplacian_sqrt=np.zeros((1, num_keypoints, num_keypoints)),
        base_quat_target=np.zeros((1, 4)),
        stance=np.zeros((1, 2)),
        valid=np.zeros(1, bool),
        q_init=np.zeros(nq),
        terrain_scale=np.zeros(()),
        object=objects,
        topology_interval=topology_interval,
    )
    return problem_spec_like(one_frame, lanes, length)


def problem_spec_like(problem: ClipProblem, lanes: int, length: int) -> ClipProblem:
    """The shapes and dtypes (jax.ShapeDtypeStructs) of `lanes` problems like `problem` padded
    to `length` frames, as stack_on_device puts them on the device."""

    def spec(rule, array):
        rows = padded_length(rule, length, problem.topology_interval)
        shape = np.shape(array) if rule == "clip" else (rows, *np.shape(array)[1:])
        return jax.ShapeDtypeStruct((lanes, *shape), device_dtype(np.asarray(array).dtype))

    return jax.tree.map(spec, frame_rules(problem), problem)
