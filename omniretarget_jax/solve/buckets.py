"""Padded and stacked problems: clips of different lengths padded to a few bucket lengths
(device_rows.bucket_length), so that they reuse a few compiled programs."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..scene.sdf import SdfGrid
from .device_rows import ProblemOnFile, device_dtype, padded, write_device_row
from .problem import ClipProblem, ObjectPose, ObjectProblem, frame_rules, padded_length


def pad_problem(problem: ClipProblem, length: int) -> ClipProblem:
    """Pad the frame axis to length by repeating the last frame, marked invalid."""
    if length < problem.num_frames:
        raise ValueError(f"cannot pad {problem.num_frames} frames to {length}")
    interval = problem.topology_interval
    return jax.tree.map(
        lambda rule, array: padded(array, rule, padded_length(rule, length, interval)), frame_rules(problem), problem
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


def stack_on_device(problems: list[ClipProblem | ProblemOnFile], length: int, batch: int, sharding=None) -> ClipProblem:
    """`batch` problems padded to `length` frames and stacked on a leading axis, on the device
    (to_device(stack_problems([pad_problem(p, length) ...]))): floating arrays float32, masks
    boolean; rows past len(problems) repeat the first problem (filler lanes).

    Each clip goes once into freshly allocated stacked arrays: a ClipProblem padded and cast
    into its rows (device_rows.write_device_row), a ProblemOnFile read into them from its clip
    file; sharding: where jax.device_put puts them (None: the default device).
    """
    first = problems[0]
    spec = problem_spec_like(first.layout if isinstance(first, ProblemOnFile) else first, batch, length)
    stacked = [np.empty(leaf.shape, leaf.dtype) for leaf in jax.tree.leaves(spec)]
    for row, problem in enumerate(problems):
        rows = [array[row, ...] for array in stacked]
        if isinstance(problem, ProblemOnFile):
            problem.read_into(rows)
        else:
            write_device_row(problem, length, rows)
    for array in stacked:
        array[len(problems) :] = array[0]
    return jax.device_put(jax.tree.unflatten(jax.tree.structure(spec), stacked), sharding)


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
    """The shapes and dtypes (jax.ShapeDtypeStructs) of `lanes` problems like `problem` (its
    leaves arrays, or anything with a shape and a dtype: a ProblemOnFile's layout) padded to
    `length` frames, as stack_on_device puts them on the device."""

    def spec(rule, array):
        array = array if hasattr(array, "dtype") else np.asarray(array)
        rows = padded_length(rule, length, problem.topology_interval)
        shape = tuple(array.shape) if rule == "clip" else (rows, *array.shape[1:])
        return jax.ShapeDtypeStruct((lanes, *shape), device_dtype(array.dtype))

    return jax.tree.map(spec, frame_rules(problem), problem)
