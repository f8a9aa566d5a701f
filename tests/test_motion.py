"""Tests for omniretarget_jax.motion: MotionData validation, coercion, resampling, grounding."""

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from omniretarget_jax.body import SMPLX_BODY_JOINTS, SMPLX_BODY_PARENTS
from omniretarget_jax.motion import (
    MotionData,
    as_motion_data,
    default_target_names,
    estimate_source_height,
    frame_ranges,
    ground,
    robust_offset,
    resample,
    scale,
)


def _positions(num_frames=4, num_targets=3, seed=0):
    return np.random.default_rng(seed).normal(size=(num_frames, num_targets, 3))


def _motion(num_frames=4, names=("a", "b", "c"), **kwargs):
    return MotionData(_positions(num_frames, len(names)), names, 30.0, **kwargs)


# ---- body names


def test_smplx_body_tree():
    assert len(SMPLX_BODY_JOINTS) == 22 and len(set(SMPLX_BODY_JOINTS)) == 22
    assert SMPLX_BODY_PARENTS.shape == (22,) and SMPLX_BODY_PARENTS[0] == -1
    assert all(SMPLX_BODY_PARENTS[j] < j for j in range(1, 22))
    names, parents = SMPLX_BODY_JOINTS, SMPLX_BODY_PARENTS
    parent = {n: names[p] for n, p in zip(names[1:], parents[1:])}
    assert parent["L_Knee"] == "L_Hip" and parent["R_Foot"] == "R_Ankle"
    assert parent["L_Collar"] == parent["R_Collar"] == parent["Neck"] == "Spine3"
    assert parent["Head"] == "Neck" and parent["R_Wrist"] == "R_Elbow"
    assert parent["L_Shoulder"] == "L_Collar"


# ---- validation


def test_valid_motion_is_normalised():
    q = np.tile([2.0, 0.0, 0.0, 0.0], (4, 1))
    m = MotionData(
        _positions().astype(np.float32).tolist(),
        ["a", "b", "c"],
        60,
        root_orientations=q,
        root_translations=np.zeros((4, 3)),
        source_path=None,
    )
    assert m.positions.dtype == np.float64 and m.positions.shape == (4, 3, 3)
    assert m.target_names == ("a", "b", "c") and isinstance(m.framerate, float)
    np.testing.assert_allclose(m.root_orientations, np.tile([1.0, 0, 0, 0], (4, 1)))
    assert m.num_frames == 4 and m.num_targets == 3
    assert m.index_of("b") == 1


def test_index_of_unknown_lists_names():
    with pytest.raises(KeyError, match="known targets.*'a', 'b', 'c'"):
        _motion().index_of("zz")


def test_nan_names_frame_and_joint_and_source():
    p = _positions()
    p[2, 1, 0] = np.nan
    p[3, 0, 2] = np.inf
    with pytest.raises(ValueError, match=r"^clip\.npz: non-finite position at frame 2, target 'b'"):
        MotionData(p, ("a", "b", "c"), 30.0, source_path="clip.npz")
    with pytest.raises(ValueError, match=r"^motion: non-finite position at frame 2"):
        MotionData(p, ("a", "b", "c"), 30.0)


@pytest.mark.parametrize("shape", [(4, 3), (4, 3, 2), (4, 3, 3, 1)])
def test_wrong_shape(shape):
    with pytest.raises(ValueError, match=r"^motion: positions must have shape \(T, J, 3\)"):
        MotionData(np.zeros(shape), ("a", "b", "c"), 30.0)


@pytest.mark.parametrize("num_frames", [0, 1])
def test_too_few_frames(num_frames):
    with pytest.raises(ValueError, match="needs at least 2 frames"):
        MotionData(np.zeros((num_frames, 3, 3)), ("a", "b", "c"), 30.0, source_path="x.npy")


def test_duplicate_names_listed():
    with pytest.raises(ValueError, match=r"^motion: duplicate target names: \['a', 'b'\]"):
        MotionData(_positions(num_targets=5), ("a", "b", "a", "c", "b"), 30.0)


def test_name_count_mismatch():
    with pytest.raises(ValueError, match="2 target names for 3 targets"):
        MotionData(_positions(), ("a", "b"), 30.0)
    with pytest.raises(ValueError, match="not a string"):
        MotionData(_positions(), "abc", 30.0)


@pytest.mark.parametrize("rate", [0.0, -30.0, float("nan"), float("inf"), "fast"])
def test_bad_framerate(rate):
    with pytest.raises(ValueError, match=r"^f\.bvh: framerate"):
        MotionData(_positions(), ("a", "b", "c"), rate, source_path="f.bvh")


def test_bad_root_arrays():
    with pytest.raises(ValueError, match=r"root_orientations must have shape \(4, 4\)"):
        _motion(root_orientations=np.zeros((4, 3)))
    with pytest.raises(ValueError, match="zero root orientation quaternion at frame 0"):
        _motion(root_orientations=np.zeros((4, 4)))
    bad = np.tile([1.0, 0, 0, 0], (4, 1))
    bad[1, 2] = np.nan
    with pytest.raises(ValueError, match="non-finite root_orientations at frame 1"):
        _motion(root_orientations=bad)
    with pytest.raises(ValueError, match=r"root_translations must have shape \(4, 3\)"):
        _motion(root_translations=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="human_height"):
        _motion(human_height=-1.0)


def test_frozen():
    m = _motion()
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.framerate = 10.0


# ---- as_motion_data


def test_default_names():
    assert default_target_names(22) == SMPLX_BODY_JOINTS
    names = default_target_names(24)
    assert names[:22] == SMPLX_BODY_JOINTS and names[22:] == ("joint_22", "joint_23")
    assert default_target_names(3) == ("joint_0", "joint_1", "joint_2")


@pytest.mark.parametrize("num_targets", [3, 22, 25])
def test_from_array(num_targets):
    p = _positions(num_targets=num_targets)
    m = as_motion_data(p)
    assert m.target_names == default_target_names(num_targets)
    assert m.framerate == 30.0 and m.source_path is None
    np.testing.assert_array_equal(m.positions, p)
    m = as_motion_data(p, framerate=120, target_names=[f"t{i}" for i in range(num_targets)])
    assert m.framerate == 120.0 and m.target_names[0] == "t0"


def test_from_npy(tmp_path):
    p = _positions(num_targets=22)
    path = tmp_path / "clip.npy"
    np.save(path, p)
    for source in (path, str(path)):
        m = as_motion_data(source, framerate=60.0)
        assert m.source_path == str(path) and m.framerate == 60.0
        assert m.target_names == SMPLX_BODY_JOINTS
        np.testing.assert_array_equal(m.positions, p)


def test_from_npy_errors_name_the_file(tmp_path):
    wrong = tmp_path / "wrong.npy"
    np.save(wrong, np.zeros((5, 3)))
    with pytest.raises(ValueError, match=r"wrong\.npy: expected positions of shape \(T, J, 3\)"):
        as_motion_data(wrong)
    garbage = tmp_path / "garbage.npy"
    garbage.write_bytes(b"not a numpy file")
    with pytest.raises(ValueError, match=r"garbage\.npy: cannot read"):
        as_motion_data(garbage)
    with pytest.raises(FileNotFoundError, match=r"missing\.npy"):
        as_motion_data(tmp_path / "missing.npy")
    with pytest.raises(ValueError, match=r"clip\.bvh: only \.npy"):
        as_motion_data(tmp_path / "clip.bvh")
    nan = tmp_path / "nan.npy"
    bad = _positions()
    bad[1, 2, 2] = np.nan
    np.save(nan, bad)
    message = r"nan\.npy: non-finite position at frame 1, target 'joint_2'"
    with pytest.raises(ValueError, match=message):
        as_motion_data(nan)


def test_from_motion_data_and_source():
    m = _motion()
    assert as_motion_data(m) is m
    faster = as_motion_data(m, framerate=60.0)
    assert faster.framerate == 60.0 and faster.target_names == m.target_names

    class Source:
        def load(self):
            return m

    assert as_motion_data(Source()) is m
    assert as_motion_data(Source(), framerate=15.0).framerate == 15.0

    class BadSource:
        def load(self):
            return np.zeros((4, 3, 3))

    with pytest.raises(TypeError, match="not MotionData"):
        as_motion_data(BadSource())
    with pytest.raises(TypeError):
        as_motion_data({"positions": 1})


# ---- resample


def _linear_motion(num_frames, rate):
    t = np.arange(num_frames) / rate
    p = np.stack([np.stack([t, 2 * t + j, -t], axis=1) for j in range(3)], axis=1)
    return MotionData(p, ("a", "b", "c"), rate, root_translations=p[:, 0] * 3.0)


def test_resample_linear_exact():
    m = _linear_motion(121, 120.0)
    r = resample(m, 30.0)
    assert r.num_frames == 31 and r.framerate == 30.0
    np.testing.assert_allclose(r.positions, m.positions[::4], atol=1e-12)
    np.testing.assert_allclose(r.root_translations, m.root_translations[::4], atol=1e-12)
    # Up-sampling a linear motion is exact too, and ends at the last sample time.
    u = resample(_linear_motion(31, 30.0), 120.0)
    assert u.num_frames == 121
    np.testing.assert_allclose(u.positions, m.positions, atol=1e-12)


def test_resample_unaligned_end_and_too_short():
    m = _linear_motion(11, 10.0)  # 1.0 s
    r = resample(m, 3.0)  # times 0, 1/3, 2/3, 1
    assert r.num_frames == 4
    np.testing.assert_allclose(r.positions[:, 0, 0], [0, 1 / 3, 2 / 3, 1], atol=1e-12)
    r = resample(m, 7.0)  # 0 .. 6/7, 1.0 is not on the grid
    assert r.num_frames == 8
    for frames in (2, 4):
        with pytest.raises(ValueError, match=f"clip of {frames} frames at 120 fps is too short to resample to 30 fps") as info:
            resample(_linear_motion(frames, 120.0), 30.0)
        assert "gives 1 frame" in str(info.value) and "at 120 fps that is at least 5 frames" in str(info.value)
    assert resample(_linear_motion(5, 120.0), 30.0).num_frames == 2  # the least that resamples
    with pytest.raises(ValueError, match="at 75 fps that is at least 4 frames"):
        resample(_linear_motion(3, 75.0), 30.0)
    assert resample(_linear_motion(4, 75.0), 30.0).num_frames == 2
    with pytest.raises(ValueError, match="framerate"):
        resample(m, 0.0)


def test_resample_slerp_about_z():
    angles = np.deg2rad([0.0, 90.0, 180.0, 170.0])
    q = Rotation.from_euler("z", angles[:, None]).as_quat()[:, [3, 0, 1, 2]]
    m = MotionData(np.zeros((4, 1, 3)), ("a",), 10.0, root_orientations=q)
    r = resample(m, 20.0)
    assert r.num_frames == 7
    got = Rotation.from_quat(r.root_orientations[:, [1, 2, 3, 0]])
    expected = np.deg2rad([0.0, 45.0, 90.0, 135.0, 180.0, 175.0, 170.0])
    err = (got * Rotation.from_euler("z", expected[:, None]).inv()).magnitude()
    np.testing.assert_allclose(err, 0.0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(r.root_orientations, axis=1), 1.0)


def test_resample_slerp_shortest_path():
    # q and -q are the same rotation: interpolation must not go the long way round.
    q0 = np.array([1.0, 0, 0, 0])
    q1 = -Rotation.from_euler("z", [[0.2]]).as_quat()[0, [3, 0, 1, 2]]
    m = MotionData(np.zeros((2, 1, 3)), ("a",), 1.0, root_orientations=np.stack([q0, q1]))
    mid = resample(m, 2.0).root_orientations[1]
    angle = Rotation.from_quat(mid[[1, 2, 3, 0]]).as_rotvec()
    np.testing.assert_allclose(angle, [0, 0, 0.1], atol=1e-12)


def test_resample_same_rate_returns_same():
    m = _linear_motion(10, 30.0)
    assert resample(m, 30.0) is m
    assert resample(m, 30.0 + 1e-12) is m


# ---- ground, scale, height


def _standing(lowest: np.ndarray) -> MotionData:
    """Targets a (pelvis), b, c (feet) that stand still; foot c's z per frame is lowest (T,),
    foot b 5 cm above it; everything 1 m up in root_translations too."""
    num = len(lowest)
    p = np.zeros((num, 3, 3))
    p[:, 0] = [0.0, 0.0, 1.0]
    p[:, 1] = [0.0, 0.1, 0.0]
    p[:, 2] = [0.0, -0.1, 0.0]
    p[:, 1, 2], p[:, 2, 2] = lowest + 0.05, lowest
    return MotionData(p, ("a", "b", "c"), 30.0, root_translations=p[:, 0])


def test_ground():
    """Flat ground: offset = the GROUND_PERCENTILE-th percentile of the per-frame lowest foot z
    over stance frames; one frame with a foot 40 cm under the floor moves nothing."""
    lowest = np.full(20, 0.3)
    lowest[7] = -0.1
    m = _standing(lowest)
    with pytest.warns(UserWarning, match=r"40 cm into the scene .* in 1 frames at 30 frames/s: 7$"):
        g, offset = ground(m, ["b", "c"])
    assert offset == pytest.approx(0.3)  # the minimum would be -0.1
    np.testing.assert_allclose(g.positions[..., 2], m.positions[..., 2] - 0.3)
    np.testing.assert_allclose(g.positions[..., :2], m.positions[..., :2])
    np.testing.assert_allclose(g.root_translations[:, 2], m.root_translations[:, 2] - 0.3)
    assert m.positions[0, 2, 2] == 0.3  # the input is untouched
    with pytest.raises(KeyError, match="known targets"):
        ground(m, ["L_Foot"])


def test_ground_at_foot_heights():
    """Each foot target f's sole point is h_f below it: the gaps are z_tf - h_f."""
    m = _standing(np.linspace(0.2, 0.3, 11))
    g, offset = ground(m, ["b", "c"], foot_heights=[0.06, 0.01])
    assert offset == pytest.approx(min(0.22 - 0.01, 0.22 + 0.05 - 0.06))  # 20th percentile of 0.2..0.3
    np.testing.assert_allclose(g.positions[..., 2], m.positions[..., 2] - offset)


def test_ground_follows_the_stance_feet():
    """A foot that moves (horizontal speed above stance_speed) is not in stance: a swing foot
    low in the scene moves nothing; with no stance foot anywhere all frames count."""
    m = _standing(np.full(12, 0.3))
    p = m.positions.copy()
    p[:, 1, 0] = np.arange(12) * 0.1  # foot b swings at 3 m/s ...
    p[:, 1, 2] = 0.0  # ... 30 cm below foot c
    swing = dataclasses.replace(m, positions=p)
    with pytest.warns(UserWarning, match=r"30 cm into the scene .*: 0-11$"):
        assert ground(swing, ["b", "c"])[1] == pytest.approx(0.3)
    assert ground(swing, ["b", "c"], stance_speed=10.0)[1] == pytest.approx(0.0)
    assert ground(swing, ["b"])[1] == pytest.approx(0.0)  # b alone: never in stance, all frames


def test_robust_offset():
    """The percentile over frames of each frame's lowest stance gap: frames with no stance foot
    or no support (NaN) are left out; no support anywhere is an error."""
    gaps = np.array([[0.1, 0.2]] * 9 + [[-0.5, 0.2]])  # one frame with a foot deep in a wall
    stance = np.ones_like(gaps, bool)
    assert robust_offset(gaps, stance) == pytest.approx(0.1)
    assert robust_offset(gaps, stance, percentile=0.0) == pytest.approx(-0.5)  # the minimum
    stance[:, 0] = False
    assert robust_offset(gaps, stance) == pytest.approx(0.2)
    gaps[:5, 1] = np.nan
    stance[:] = True
    assert robust_offset(gaps[:5], stance[:5]) == pytest.approx(0.1)
    assert robust_offset(np.array([[0.0, 1.0], [0.4, 0.4]]), np.array([[False, True], [True, False]]), 50.0) == pytest.approx(0.7)
    with pytest.raises(ValueError, match="no foot has a support"):
        robust_offset(np.full((3, 2), np.nan), np.ones((3, 2), bool))


def test_frame_ranges():
    assert frame_ranges(np.array([3, 4, 5, 9, 11, 12])) == "3-5, 9, 11-12"
    assert frame_ranges(np.array([0])) == "0"


def test_ground_on_a_support_below():
    """support gives the surface straight below each sole point: over a 0.3 m step the soles
    land on its top, beside it on the floor."""
    p = np.zeros((10, 2, 3))
    p[:, 0] = [-2.0, 0.0, 1.0]
    p[:, 1] = [0.5, 0.0, 1.36]

    def support(points):
        return np.where((points[:, 0] >= 0.0) & (points[:, 2] >= 0.3 - 0.1), 0.3, 0.0)

    m = MotionData(p, ("a", "b"), 30.0)
    g, offset = ground(m, ["b"], [0.06], support=support)
    assert offset == pytest.approx(1.0)  # on the step's top, not the floor
    np.testing.assert_allclose(g.positions[:, 1, 2], 0.36)
    g, offset = ground(m, ["a"], [0.06], support=support)
    assert offset == pytest.approx(0.94)


def test_scale():
    m = _motion(root_translations=np.ones((4, 3)), human_height=1.7)
    s = scale(m, 0.5)
    np.testing.assert_allclose(s.positions, m.positions * 0.5)
    np.testing.assert_allclose(s.root_translations, 0.5)
    assert s.human_height == pytest.approx(0.85)
    assert scale(_motion(), 2.0).human_height is None
    with pytest.raises(ValueError, match="scale factor"):
        scale(m, 0.0)


def _standing_clip(head_z, foot_z):
    """Targets head, l_foot, r_foot over frames: head (T,), feet (T, 2) z values."""
    head_z = np.asarray(head_z, dtype=float)
    p = np.zeros((head_z.size, 3, 3))
    p[:, 0, 2] = head_z
    p[:, 1:, 2] = foot_z
    return MotionData(p, ("head", "l_foot", "r_foot"), 30.0)


def test_estimate_source_height():
    m = _standing_clip([1.5, 1.6, 1.55], [[0.05, 0.1], [0.05, 0.02], [0.3, 0.3]])
    # per frame head - lowest foot: 1.45, 1.58, 1.25 -> max 1.58, + 0.12
    assert estimate_source_height(m, "head", ["l_foot", "r_foot"]) == pytest.approx(1.70)
    assert estimate_source_height(m, "head", ["l_foot"], head_top_offset=0.0) == pytest.approx(1.55)
    short = _standing_clip([1.0, 1.0], [[0.0, 0.0], [0.0, 0.0]])
    assert estimate_source_height(short, "head", ["l_foot", "r_foot"]) == pytest.approx(1.4)
    tall = _standing_clip([2.5, 2.5], [[0.0, 0.0], [0.0, 0.0]])
    assert estimate_source_height(tall, "head", ["l_foot", "r_foot"]) == pytest.approx(2.2)
    assert estimate_source_height(tall, "head", ["l_foot"], clip=(1.0, 3.0)) == pytest.approx(2.62)
    known = dataclasses.replace(tall, human_height=1.62)
    assert estimate_source_height(known, "head", ["l_foot"]) == 1.62
    with pytest.raises(KeyError):
        estimate_source_height(m, "Head", ["l_foot"])


def test_stance_flags_from_the_horizontal_step():
    """A toe that lifts 2 cm in a frame while it moves 0.6 cm horizontally is in stance (its 3-D
    step, 2.1 cm, is not what counts); one moving 1.5 cm horizontally is not."""
    from omniretarget_jax.prepare import stance_flags

    p = np.zeros((4, 2, 3))
    p[:, 0, 2] = [0.0, 0.02, 0.04, 0.04]  # left toe lifts 2 cm per frame ...
    p[:, 0, 0] = [0.0, 0.006, 0.012, 0.027]  # ... moving 0.6 cm, then 1.5 cm forward
    p[:, 1, 1] = [0.0, 0.0, 0.0, 0.009]  # right toe: still, then 0.9 cm sideways
    m = MotionData(p, ("toe_l", "toe_r"), 30.0)
    flags = stance_flags(m, ["toe_l", "toe_r"], speed=0.3)  # 1 cm per frame at 30 frames/s
    assert flags.tolist() == [[0.0, 0.0], [1.0, 1.0], [1.0, 1.0], [0.0, 1.0]]


def test_matrix_to_quaternion_equals_scipy_on_every_branch():
    """prepare.matrix_to_quaternion against scipy's Rotation (w >= 0): random rotations and
    rotations by pi about x, y, z and a diagonal (each branch of the table: w, x, y, z
    largest)."""
    from omniretarget_jax.prepare import matrix_to_quaternion

    half_turns = Rotation.from_rotvec(np.pi * np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1] / np.sqrt(3)]))
    rotations = Rotation.concatenate([Rotation.random(200, random_state=5), half_turns, Rotation.identity(1)])
    expected = rotations.as_quat()[:, [3, 0, 1, 2]]
    expected *= np.where(expected[:, :1] < 0, -1.0, 1.0)
    quaternions = matrix_to_quaternion(rotations.as_matrix().reshape(5, 41, 3, 3)).reshape(-1, 4)
    # a half turn's q and -q both have w = 0: compare up to sign there
    sign = np.where(np.sum(quaternions * expected, axis=-1, keepdims=True) < 0, -1.0, 1.0)
    np.testing.assert_allclose(quaternions * sign, expected, atol=1e-12)
    np.testing.assert_array_less(-1e-15, quaternions[:, 0])


def test_yaw_only_is_the_heading_of_the_rotated_x_axis():
    from omniretarget_jax.prepare import yaw_only

    for rotation in Rotation.random(20, random_state=6):
        forward = rotation.apply([1.0, 0.0, 0.0])
        heading = np.arctan2(forward[1], forward[0])
        x, y, z, w = rotation.as_quat()
        np.testing.assert_allclose(yaw_only(np.array([w, x, y, z])), [np.cos(heading / 2), 0, 0, np.sin(heading / 2)], atol=1e-12)
        np.testing.assert_allclose(yaw_only(-3.0 * np.array([w, x, y, z])), yaw_only(np.array([w, x, y, z])), atol=1e-12)
