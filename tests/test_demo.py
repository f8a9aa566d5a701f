"""Tests for omniretarget_jax.demo: the procedural SMPL-X body motion."""

import numpy as np
import pytest

from omniretarget_jax.body import SMPLX_BODY_JOINTS, SMPLX_BODY_PARENTS
from omniretarget_jax.body.demo_skeleton import HEAD_TOP_OFFSET
from omniretarget_jax.demo import demo_motion, standing, t_pose

J = {name: i for i, name in enumerate(SMPLX_BODY_JOINTS)}
FEET = [J["L_Foot"], J["R_Foot"], J["L_Ankle"], J["R_Ankle"]]


@pytest.fixture(scope="module")
def clip():
    return demo_motion()


def _segment_lengths(positions):
    """(T, 21) distance of every joint to its parent."""
    return np.linalg.norm(positions[:, 1:] - positions[:, SMPLX_BODY_PARENTS[1:]], axis=2)


def _frames(clip, start, stop):
    return slice(int(round(start * clip.framerate)), int(round(stop * clip.framerate)))


def test_shape_and_fields(clip):
    assert clip.positions.shape == (300, 22, 3)
    assert clip.target_names == SMPLX_BODY_JOINTS
    assert clip.framerate == 30.0
    assert clip.metadata == {"source": "demo"}
    assert clip.human_height == pytest.approx(1.70)
    assert np.isfinite(clip.positions).all()
    np.testing.assert_allclose(clip.root_translations, clip.positions[:, J["Pelvis"]])
    np.testing.assert_allclose(np.linalg.norm(clip.root_orientations, axis=1), 1.0)


def test_deterministic(clip):
    again = demo_motion()
    np.testing.assert_array_equal(again.positions, clip.positions)
    np.testing.assert_array_equal(again.root_orientations, clip.root_orientations)


def test_same_motion_at_any_rate(clip):
    fast = demo_motion(10.0, 60.0)
    assert fast.positions.shape == (600, 22, 3)
    np.testing.assert_allclose(fast.positions[::2], clip.positions, atol=1e-9)


def test_feet_on_but_never_below_ground(clip):
    feet_z = clip.positions[:, FEET, 2]
    assert feet_z.min() >= 0.0
    assert feet_z.min() <= 0.03
    assert clip.positions[..., 2].min() >= 0.0
    for toe in ("L_Foot", "R_Foot"):
        assert clip.positions[:, J[toe], 2].min() == pytest.approx(0.02, abs=1e-6)


def test_segment_lengths_constant(clip):
    lengths = _segment_lengths(clip.positions)
    assert np.ptp(lengths, axis=0).max() < 1e-6
    rest = _segment_lengths(t_pose(2).positions)[0]
    np.testing.assert_allclose(lengths, np.broadcast_to(rest, lengths.shape), atol=1e-6)
    hip_knee = lengths[0, J["L_Knee"] - 1]
    assert hip_knee == pytest.approx(0.40)


def test_t_pose_proportions():
    pose = t_pose().positions
    assert pose.shape == (30, 22, 3)
    p = pose[0]
    assert p[J["Head"], 2] + HEAD_TOP_OFFSET == pytest.approx(1.70, abs=0.03)
    assert p[J["Pelvis"], 2] == pytest.approx(0.93, abs=0.02)
    assert p[J["L_Ankle"], 2] == pytest.approx(0.08, abs=0.01)
    assert p[J["L_Foot"], 2] == pytest.approx(0.02, abs=0.01)
    assert p[J["L_Foot"], 0] - p[J["L_Ankle"], 0] == pytest.approx(0.14, abs=0.01)
    assert abs(p[J["L_Shoulder"], 1]) == pytest.approx(0.18, abs=0.01)
    for side, sign in (("L", 1.0), ("R", -1.0)):
        wrist, shoulder = p[J[f"{side}_Wrist"]], p[J[f"{side}_Shoulder"]]
        assert wrist[2] == pytest.approx(shoulder[2], abs=0.02)
        assert sign * (wrist[1] - shoulder[1]) == pytest.approx(0.52, abs=0.02)
    np.testing.assert_array_equal(pose[0], pose[-1])


def test_standing_arms_down():
    p = standing().positions[0]
    for side in ("L", "R"):
        shoulder, elbow, wrist = (p[J[f"{side}_{n}"]] for n in ("Shoulder", "Elbow", "Wrist"))
        assert shoulder[2] - wrist[2] > 0.45
        assert abs(wrist[1]) < 0.35
        upper, fore = elbow - shoulder, wrist - elbow
        bend = np.degrees(np.arccos(upper @ fore / np.linalg.norm(upper) / np.linalg.norm(fore)))
        assert 5.0 < bend < 30.0
        assert wrist[0] > elbow[0]  # the forearm points a little forward
    assert standing(5, 60.0).framerate == 60.0


def test_walk_moves_pelvis_forward(clip):
    pelvis = clip.positions[:, J["Pelvis"]]
    start, end_of_walk = pelvis[0], pelvis[int(4.0 * clip.framerate)]
    assert end_of_walk[0] - start[0] > 1.5
    assert abs(end_of_walk[1] - start[1]) < 0.05
    walk = pelvis[_frames(clip, 1.5, 3.0), 2]
    assert 0.02 < np.ptp(walk) < 0.08  # a vertical bob, not a crouch


def test_turn_faces_left(clip):
    p = clip.positions
    right = p[-1, J["R_Hip"]] - p[-1, J["L_Hip"]]  # initially -Y; after a left turn +X
    assert right[0] / np.linalg.norm(right) > 0.99
    q = clip.root_orientations[-1]
    assert abs(q[0]) == pytest.approx(np.cos(np.pi / 4), abs=1e-6)  # 90 degrees about z


def test_squat_lowers_pelvis(clip):
    pelvis_z = clip.positions[:, J["Pelvis"], 2]
    assert pelvis_z[0] - pelvis_z[_frames(clip, 5.5, 8.0)].min() > 0.25
    squat = clip.positions[int(6.7 * clip.framerate)]
    thigh = squat[J["L_Knee"]] - squat[J["L_Hip"]]
    shin = squat[J["L_Ankle"]] - squat[J["L_Knee"]]
    knee = np.degrees(np.arccos(thigh @ shin / np.linalg.norm(thigh) / np.linalg.norm(shin)))
    assert 80.0 < knee < 120.0


def test_reach_raises_right_wrist_above_head(clip):
    p = clip.positions[_frames(clip, 7.5, 9.5)]
    assert (p[:, J["R_Wrist"], 2] - p[:, J["Head"], 2]).max() > 0.2
    assert (p[:, J["L_Wrist"], 2] < p[:, J["Head"], 2]).all()


def test_planted_toes_do_not_slide(clip):
    fps = clip.framerate
    for toe in ("L_Foot", "R_Foot"):
        path = clip.positions[:, J[toe]]
        speed = np.linalg.norm(np.diff(path[:, :2], axis=0), axis=1) * fps
        low = (path[1:, 2] < 0.03) & (path[:-1, 2] < 0.03)
        assert low.sum() > 0.5 * low.size
        assert speed[low].max() < 0.3  # the brief's check
        assert speed[low].max() < 1e-6  # what this generator actually does: planted is still
        assert speed.max() > 2.0  # and the feet really do swing forward when lifted


def test_smooth_and_continuous_across_cycles():
    long = demo_motion(25.0, 60.0)
    assert long.positions.shape == (1500, 22, 3)
    speed = np.linalg.norm(np.diff(long.positions, axis=0), axis=2) * 60.0
    assert speed.max() < 8.0  # no jumps, at the cycle boundaries (10 s, 20 s) or anywhere
    boundary = speed[590:610].max()
    assert boundary < 0.5  # standing still while one cycle hands over to the next
    assert np.ptp(_segment_lengths(long.positions), axis=0).max() < 1e-6
    assert long.positions[:, FEET, 2].min() >= 0.0
    # The second cycle walks along +Y (after the first turn).
    pelvis = long.positions[:, J["Pelvis"]]
    assert pelvis[int(14 * 60), 1] - pelvis[int(10 * 60), 1] > 1.5


def test_short_and_invalid_durations():
    assert demo_motion(2.0, 30.0).positions.shape == (60, 22, 3)
    with pytest.raises(ValueError, match="at least 2 frames"):
        demo_motion(0.01, 30.0)
