"""A clip's problem as the device holds it, without JAX (worker processes use it).

Bucket lengths, the padding of each leaf along the frame axis (its frame rule, problem.
frame_rules), the device's dtypes, and a problem's device rows: its leaves padded to its
bucket length and cast, one row of each of a batch's stacked arrays. A worker writes those rows
into the clip file after the pickled clip (write_device_rows); the lead reads them straight
into the batch's arrays (ProblemOnFile.read_into: one read a clip).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ..files import read_arrays, write_arrays
from .problem import ClipProblem, padded_length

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


def device_dtype(dtype) -> np.dtype:
    """The dtype that an array of dtype has on the device: float32 for floating."""
    return np.dtype(np.float32) if np.dtype(dtype).kind == "f" else np.dtype(dtype)


def padded(array, rule: str, length: int, out=None) -> np.ndarray:
    """array padded along its leading axis to length (problem.padded_length of the rule) by its
    frame rule (problem.frame_rules): "repeat" and "blocks" its last row, "invalid" False; a
    "clip" array as it is. Written into out (an array of the padded shape, cast to its dtype)
    when given."""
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


@dataclass(frozen=True)
class LeafRow:
    """The shape and dtype of one leaf's row in a batch as the device holds it (padded, cast)."""

    shape: tuple[int, ...]
    dtype: np.dtype

    @property
    def nbytes(self) -> int:
        return math.prod(self.shape) * self.dtype.itemsize


def map_leaves(function, tree, rule: str | None = None, field_name: str = ""):
    """tree (a ClipProblem) with each leaf x replaced by function(rule, x), rule its frame rule
    (its field's metadata "frames", or the enclosing field's: problem.frame_rules), called in
    the order of jax.tree.leaves(tree); static fields and None kept. TypeError naming a field
    whose leaf has no rule."""
    if tree is None:
        return None
    if isinstance(tree, LeafRow) or not dataclasses.is_dataclass(tree):
        if rule is None:
            raise TypeError(f"{field_name or type(tree).__name__} has no 'frames' metadata")
        return function(rule, tree)
    changes = {}
    for f in dataclasses.fields(tree):
        if not f.metadata.get("static"):
            name = f"{type(tree).__name__}.{f.name}"
            changes[f.name] = map_leaves(function, getattr(tree, f.name), f.metadata.get("frames", rule), name)
    return dataclasses.replace(tree, **changes)


def device_row_layout(problem: ClipProblem, length: int) -> ClipProblem:
    """The problem with each leaf replaced by its LeafRow: padded to `length` frames
    (padded_length of its rule), cast to device_dtype."""

    def row(rule, array):
        shape = np.shape(array)
        if rule != "clip":
            shape = (padded_length(rule, length, problem.topology_interval), *shape[1:])
        return LeafRow(tuple(shape), device_dtype(np.asarray(array).dtype))

    return map_leaves(row, problem)


def leaves(tree) -> list:
    """The leaves of a ClipProblem (or of its device_row_layout) in jax.tree.leaves order."""
    found = []
    map_leaves(lambda _, leaf: found.append(leaf), tree)
    return found


def write_device_row(problem: ClipProblem, length: int, rows: list[np.ndarray]) -> None:
    """Each leaf of problem padded to `length` frames into its row (rows: one array per leaf,
    in leaves() order, of the device_row_layout's shape and dtype)."""
    pairs = []
    map_leaves(lambda rule, array: pairs.append((rule, array)), problem)
    for (rule, array), row in zip(pairs, rows, strict=True):
        padded(array, rule, 0 if rule == "clip" else row.shape[0], row)


@dataclass(frozen=True)
class ProblemOnFile:
    """A clip's problem in a clip file as its device rows (device_row_layout), back to back
    from byte `offset` in leaves() order: what the lead stacks without unpickling it.
    layout: the ClipProblem of LeafRows (padded to the clip's bucket length), rows: its
    leaves(); num_frames: the clip's own frame count."""

    path: str
    offset: int
    layout: ClipProblem
    rows: tuple[LeafRow, ...]
    num_frames: int

    @property
    def object(self):
        """The layout's ObjectProblem (of LeafRows), None without an object."""
        return self.layout.object

    def read_into(self, rows: list[np.ndarray]) -> None:
        """Read each leaf's row into rows (C-contiguous arrays of its LeafRow's shape and dtype,
        in leaves() order) with one read (files.read_arrays); ValueError for rows that do not
        fit, OSError naming the file where it falls short."""
        for row, spec in zip(rows, self.rows, strict=True):
            if row.shape != spec.shape or row.dtype != spec.dtype or not row.flags.c_contiguous:
                raise ValueError(f"{self.path}: a row of {spec.shape} {spec.dtype} does not fit {row.shape} {row.dtype}")
        read_arrays(self.path, [(self.offset, rows, "the problem's device rows")])


def write_device_rows(problem: ClipProblem, file) -> ProblemOnFile:
    """Append the problem's device rows, padded to its bucket length, to an open binary file
    (at its current position): the ProblemOnFile that reads them back."""
    length = bucket_length(problem.num_frames)
    layout = device_row_layout(problem, length)
    specs = tuple(leaves(layout))
    rows = [np.empty(spec.shape, spec.dtype) for spec in specs]
    write_device_row(problem, length, rows)
    offset = write_arrays(file, rows)[0]
    return ProblemOnFile(file.name, offset, layout, specs, problem.num_frames)
