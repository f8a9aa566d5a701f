"""A problem's device rows (solve/device_rows.py): the JAX-free leaf walk, the rows in a clip
file, and the errors that name the file."""

import jax
import numpy as np
import pytest

from omniretarget_jax.scene.sdf import SdfGrid
from omniretarget_jax.solve import device_rows
from omniretarget_jax.solve.buckets import pad_problem, stack_on_device, to_device
from omniretarget_jax.solve.problem import ClipProblem, ObjectPose, ObjectProblem, frame_rules


def problem(frames: int = 70, keypoints: int = 5, interval: int = 4, with_object: bool = True) -> ClipProblem:
    """A ClipProblem of random float64 arrays (the worker's dtypes), with an object."""
    rng = np.random.default_rng(frames)
    blocks = -(-frames // interval)
    objects = None
    if with_object:
        objects = ObjectProblem(
            grid=SdfGrid(origin=rng.normal(size=3), spacing=np.float64(0.02), values=rng.normal(size=(4, 4, 4))),
            pose=ObjectPose(rotation=rng.normal(size=(frames, 3, 3)), translation=rng.normal(size=(frames, 3)), scale=rng.random(frames)),
        )
    return ClipProblem(
        targets=rng.normal(size=(frames, keypoints, 3)),
        laplacian_sqrt=rng.normal(size=(blocks, keypoints, keypoints)).astype(np.float32),
        base_quat_target=rng.normal(size=(frames, 4)),
        stance=rng.random((frames, 2)),
        valid=np.ones(frames, bool),
        q_init=rng.normal(size=9),
        terrain_scale=np.float64(1.0),
        object=objects,
        topology_interval=interval,
    )


def test_leaves_come_in_jax_order_with_their_frame_rules():
    clip = problem()
    assert all(a is b for a, b in zip(device_rows.leaves(clip), jax.tree.leaves(clip), strict=True))
    rules = []
    device_rows.map_leaves(lambda rule, _: rules.append(rule), clip)
    fields = ["repeat", "blocks", "repeat", "repeat", "invalid", "clip", "clip"]  # targets ... terrain_scale
    assert rules == [*fields, "clip", "clip", "clip", "repeat", "repeat", "repeat"]  # object grid, pose
    assert jax.tree.leaves(frame_rules(clip)) == rules
    with pytest.raises(TypeError, match="ObjectPose.rotation has no 'frames' metadata"):
        device_rows.map_leaves(lambda rule, leaf: leaf, clip.object.pose)


def test_rows_on_file_stack_as_the_problem_does(tmp_path):
    """Two clips of one bucket (70 and 64 frames -> 80), one with an object each, through clip
    files: the stacked arrays equal the padded, cast, stacked problems (filler lane included)."""
    for with_object in (True, False):
        clips = [problem(70, with_object=with_object), problem(65, with_object=with_object)]
        on_file = []
        for number, clip in enumerate(clips):
            with open(tmp_path / f"{number}.bin", "wb") as file:
                file.write(b"the pickled clip comes first")
                on_file.append(device_rows.write_device_rows(clip, file))
        assert [p.num_frames for p in on_file] == [70, 65]
        assert device_rows.bucket_length(70) == device_rows.bucket_length(65) == 80
        stacked = jax.device_get(stack_on_device(on_file, 80, 3))
        expected = [jax.device_get(to_device(pad_problem(clip, 80))) for clip in (*clips, clips[0])]
        for leaf, *rows in zip(jax.tree.leaves(stacked), *map(jax.tree.leaves, expected), strict=True):
            assert leaf.dtype == rows[0].dtype and leaf.dtype != np.float64
            np.testing.assert_array_equal(leaf, np.stack(rows))


def test_a_short_clip_file_is_named(tmp_path):
    path = tmp_path / "0.bin"
    with open(path, "wb") as file:
        on_file = device_rows.write_device_rows(problem(), file)
    with open(path, "r+b") as file:
        file.truncate(on_file.offset + 100)
    rows = [np.empty(row.shape, row.dtype) for row in on_file.rows]
    with pytest.raises(OSError, match=str(path)):
        on_file.read_into(rows)


def test_rows_of_another_bucket_are_refused_with_the_file_named(tmp_path):
    path = tmp_path / "0.bin"
    with open(path, "wb") as file:
        on_file = device_rows.write_device_rows(problem(70), file)
    with pytest.raises(ValueError, match=str(path)):
        stack_on_device([on_file], 96, 2)
    assert on_file.rows[0].shape == (80, 5, 3)


def test_rows_are_read_where_the_platform_has_no_preadv(tmp_path, monkeypatch):
    import os

    path = tmp_path / "0.bin"
    with open(path, "wb") as file:
        on_file = device_rows.write_device_rows(problem(), file)
    rows = [np.empty(row.shape, row.dtype) for row in on_file.rows]
    on_file.read_into(rows)
    monkeypatch.delattr(os, "preadv")
    again = [np.empty(row.shape, row.dtype) for row in on_file.rows]
    on_file.read_into(again)
    for a, b in zip(rows, again, strict=True):
        np.testing.assert_array_equal(a, b)
