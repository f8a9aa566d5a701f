"""The retargeting solver end to end on the shipped G1 profile (its hard constraints): energy
decrease (without the constraints), exact joint limits, unit quaternions, tracking of still
poses, stream = batch, determinism, padding and vmap invariance, buckets, retarget_motion's
scale, and clear errors for bad input.

One module-scoped retargeter and a handful of 2 s clips keep the JIT compiles few: the 64-frame
bucket (shared by every clip here; once more without the constraints), the stream's per-frame
solves, one unpadded length and one vmapped batch. Robot points are recomputed on the host with mujoco.mj_kinematics (float64), an
independent forward kinematics.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from omniretarget_jax import mesh
from omniretarget_jax.body.names import SMPLX_BODY_JOINTS
from omniretarget_jax.demo import demo_motion, standing, t_pose
from omniretarget_jax.metrics import evaluator_from_profile
from omniretarget_jax.motion import as_motion_data, estimate_source_height
from omniretarget_jax.retargeter import from_profile
from omniretarget_jax.robot import load_robot_config
from omniretarget_jax.solve.buckets import bucket_length, pad_problem, stack_problems
from omniretarget_jax.solve.clip import solve_clips
from omniretarget_jax.solve.frame import EXTRA_ITERATIONS

SMPLX = list(SMPLX_BODY_JOINTS)


@pytest.fixture(scope="module")
def profile():
    return load_robot_config()


@pytest.fixture(scope="module")
def retargeter(profile):
    return from_profile(profile)


@pytest.fixture(scope="module")
def demo():
    return demo_motion(duration=2.0)


@pytest.fixture(scope="module")
def result(retargeter, demo):
    return retargeter.retarget(demo)


@pytest.fixture(scope="module")
def unconstrained(profile):
    """The retargeter with penetration_resolver "none": its merit is the energy E alone."""
    return from_profile(profile, retargeting={**profile["retargeting"], "penetration_resolver": "none"})


@pytest.fixture(scope="module")
def unconstrained_result(unconstrained, demo):
    return unconstrained.retarget(demo)


@pytest.fixture(scope="module")
def still_results(retargeter):
    return {"t_pose": retargeter.retarget(t_pose()), "standing": retargeter.retarget(standing())}


def robot_points(retargeter, qpos: np.ndarray) -> np.ndarray:
    """Mapped robot points (T, K, 3) at qpos (T, nq): mj_kinematics body pose + xmat @ offset."""
    model = retargeter.model
    data = mujoco.MjData(model)
    body = mujoco.mjtObj.mjOBJ_BODY
    ids = [mujoco.mj_name2id(model, body, n) for n in retargeter.mapping.body_names]
    offsets = np.asarray(retargeter.mapping.offsets, float)
    out = []
    for q in qpos:
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        rotations = data.xmat[ids].reshape(-1, 3, 3)
        out.append(data.xpos[ids] + np.einsum("kij,kj->ki", rotations, offsets))
    return np.stack(out)


def _rotation(quat_wxyz: np.ndarray) -> Rotation:
    """scipy Rotation of wxyz quaternions (..., 4)."""
    return Rotation.from_quat(np.concatenate([quat_wxyz[..., 1:], quat_wxyz[..., :1]], -1))


def host_energy(retargeter, result) -> np.ndarray:
    """The per-frame energy (frame.py's docstring) at the returned qpos, computed in numpy:
    |C (P - S)|^2 + w_s |q - q_prev|^2 + w_o |log(R R_t^T)|^2 + sum_j w_j (theta_j - c_j)^2."""
    problem = result.prepared.problem
    qpos = result.qpos
    c = retargeter.config
    points = robot_points(retargeter, qpos)
    laplacian = mesh.laplacian_energy(problem.laplacian_sqrt, points, problem.targets)
    base = _rotation(qpos[:, 3:7])
    orientation = np.sum((base * _rotation(problem.base_quat_target).inv()).as_rotvec() ** 2, axis=1)
    prior = np.zeros(qpos.shape[1] - 7)
    for name, weight in c.joint_prior_weights.items():
        prior[retargeter.get_joint_names().index(name)] = weight
    for name in retargeter.untracked_joints:
        k = retargeter.get_joint_names().index(name)
        prior[k] = max(prior[k], c.untracked_joint_prior_weight)
    prior_term = np.sum(prior * (qpos[:, 7:] - retargeter.neutral_joints) ** 2, axis=1)
    smooth = np.zeros(len(qpos))
    q_prev = qpos[:-1]
    rotation_step = (base[1:] * base[:-1].inv()).as_rotvec()  # world-frame rotation step
    smooth[1:] = (
        np.sum((qpos[1:, :3] - q_prev[:, :3]) ** 2, 1)
        + np.sum(rotation_step**2, 1)
        + np.sum((qpos[1:, 7:] - q_prev[:, 7:]) ** 2, 1)
    )
    return laplacian + c.smoothness_weight * smooth + c.orientation_weight * orientation + prior_term


def device_problem(problem, length=None):
    """What retarget() hands the solver: padded, floats as float32 device arrays."""
    if length is not None:
        problem = pad_problem(problem, length)

    def convert(a):
        a = np.asarray(a)
        return jnp.asarray(a.astype(np.float32) if a.dtype.kind == "f" else a)

    return jax.tree.map(convert, problem)


# ---- energy and diagnostics ----------------------------------------------------------------


def test_energy_never_increases(unconstrained, unconstrained_result):
    """Without constraints a kept step lowers E (with the default hard constraints it lowers the
    merit E + psi, and E may rise where a constraint pushes)."""
    retargeter, result = unconstrained, unconstrained_result
    d = result.diagnostics
    num_frames = result.qpos.shape[0]
    assert num_frames == 60
    assert set(d) >= {"energy_initial", "energy", "accepted"}
    for key in ("energy_initial", "energy", "accepted"):
        assert d[key].shape == (num_frames,), key
        assert np.all(np.isfinite(d[key])), key
    assert np.all(d["energy"] <= d["energy_initial"])
    lower = d["energy"] < d["energy_initial"]
    # Where the source moves, the warm start is off the new optimum and the solve must improve
    # it; on still frames the previous optimum may already be optimal.
    targets = result.prepared.problem.targets
    moving = np.r_[True, np.abs(np.diff(targets, axis=0)).max(axis=(1, 2)) > 1e-3]
    assert moving.sum() >= 20
    assert lower[moving].mean() >= 0.9, f"energy strictly lower on only {lower[moving].mean():.0%} of moving frames"
    accepted = d["accepted"]
    most = retargeter.config.iterations + EXTRA_ITERATIONS  # a frame's iterations, and more while violated
    assert 0 < accepted[0] <= retargeter.config.first_frame_iterations + most  # two passes
    assert np.all((accepted[1:] >= 0) & (accepted[1:] <= most))
    np.testing.assert_array_equal(accepted > 0, lower)  # a kept step is a decrease
    # The first frame starts far from the targets (neutral joints); the solve closes most of it.
    assert d["energy"][0] < 0.2 * d["energy_initial"][0]


def test_a_clip_that_starts_lying_on_the_floor_starts_above_it(retargeter, profile):
    """The first frame's second pass (solve.clip.solve_clip) constrains the spheres near the
    ground at the first pass's solution: lying down, the torso was not among the candidates at
    the initial guess and ended the first frame 9 mm in the floor with one pass."""
    motion = standing(40)
    lying = Rotation.from_euler("y", -90, degrees=True).apply(motion.positions.reshape(-1, 3)).reshape(motion.positions.shape)
    lying[..., 2] -= lying[..., 2].min() - 0.05
    result = retargeter.retarget(dataclasses.replace(motion, positions=lying))
    depth = evaluator_from_profile(retargeter, profile).evaluate(result, clip="lying").per_frame["penetration_depth_m"]
    assert np.max(depth) <= 0.002, np.round(depth[:5], 4)


def test_reported_energy_is_energy_of_returned_qpos(retargeter, result):
    """Diagnostics' final energy equals the energy recomputed on the host at the output."""
    recomputed = host_energy(retargeter, result)
    np.testing.assert_allclose(result.diagnostics["energy"], recomputed, rtol=2e-3, atol=1e-6)


# ---- constraints ---------------------------------------------------------------------------


def _check_limits_and_quaternions(model, qpos):
    ranges = np.asarray(model.jnt_range[1:], dtype=np.float64)  # float64, joints in qpos order
    assert np.all(model.jnt_limited[1:])
    assert np.all(ranges[:, 0] <= qpos[:, 7:]), "joint below its lower limit"
    assert np.all(qpos[:, 7:] <= ranges[:, 1]), "joint above its upper limit"
    np.testing.assert_allclose(np.linalg.norm(qpos[:, 3:7], axis=1), 1.0, rtol=0, atol=1e-9)
    assert np.all(np.isfinite(qpos))


def test_joint_limits_and_unit_quaternions(retargeter, result, still_results):
    model = retargeter.model
    assert result.qpos.shape == (60, 7 + retargeter.get_robot_dof())
    assert result.qpos.dtype == np.float64
    for r in (result, *still_results.values()):
        _check_limits_and_quaternions(model, r.qpos)


# ---- tracking ------------------------------------------------------------------------------


@pytest.mark.parametrize("pose", ["t_pose", "standing"])
def test_tracks_still_poses(retargeter, still_results, pose):
    r = still_results[pose]
    points = robot_points(retargeter, r.qpos)
    targets = r.prepared.problem.targets
    assert points.shape == targets.shape
    distance = np.linalg.norm(points - targets, axis=-1)
    # Measured: t_pose mean 1.3 cm, max 3.9 cm; standing mean 1.4 cm, max 2.3 cm.
    assert distance.mean() <= 0.04, f"mean tracking error {distance.mean():.4f} m"
    assert distance.max() <= 0.10, f"largest tracking error {distance.max():.4f} m"
    # Scaled onto the robot: the source was scaled to the robot's height.
    assert r.scale == pytest.approx(retargeter.robot_height / r.prepared.source_height)


# ---- stream, determinism, padding, vmap ----------------------------------------------------


def test_stream_equals_batch(retargeter, demo, result):
    rows = list(retargeter.retarget_stream(demo))
    assert len(rows) == result.qpos.shape[0]
    stream = np.stack(rows)
    assert stream.shape == result.qpos.shape
    # Measured difference: 0 (bitwise equal on CPU).
    np.testing.assert_allclose(stream, result.qpos, rtol=0, atol=1e-4)


def test_two_runs_give_the_same_result(retargeter, demo, result):
    again = retargeter.retarget(demo)
    np.testing.assert_allclose(again.qpos, result.qpos, rtol=0, atol=1e-7)
    for key, value in result.diagnostics.items():
        np.testing.assert_allclose(again.diagnostics[key], value, rtol=0, atol=1e-7)


def lanes(problem, length):
    """The problem padded to length, as the two identical lanes retarget() solves."""
    return device_problem(stack_problems([pad_problem(problem, length)] * 2))


def test_padding_does_not_change_results(retargeter, result):
    problem = result.prepared.problem
    num_frames = problem.num_frames
    km, params = retargeter.keypoints, retargeter.params
    length = bucket_length(num_frames)
    assert length > num_frames  # the demo clip is really padded (60 -> 64)
    short_q, short_d = solve_clips(km, params, retargeter.scene, lanes(problem, length))
    long_q, long_d = solve_clips(km, params, retargeter.scene, lanes(problem, 2 * length))
    unpadded_q, padded_q = np.asarray(short_q)[0, :num_frames], np.asarray(long_q)[0]
    assert padded_q.shape == (2 * length, unpadded_q.shape[1])
    np.testing.assert_allclose(padded_q[:num_frames], unpadded_q, rtol=0, atol=1e-5)
    for key in short_d:
        np.testing.assert_allclose(
            np.asarray(long_d[key])[0, :num_frames], np.asarray(short_d[key])[0, :num_frames], rtol=1e-5, atol=1e-7
        )
    # Padded frames repeat the last configuration and report zero energy.
    last = padded_q[num_frames - 1 : num_frames]
    np.testing.assert_allclose(padded_q[num_frames:], np.repeat(last, 2 * length - num_frames, 0), atol=1e-6)
    np.testing.assert_array_equal(np.asarray(long_d["energy"])[0, num_frames:], 0.0)
    # retarget() is this solve, finished in float64.
    np.testing.assert_allclose(result.qpos, unpadded_q, rtol=0, atol=1e-5)
    # On the device (float32), joint limits already hold exactly.
    lower, upper = np.asarray(retargeter.keypoints.lower), np.asarray(retargeter.keypoints.upper)
    assert unpadded_q.dtype == np.float32
    assert np.all(lower <= unpadded_q[:, 7:]) and np.all(unpadded_q[:, 7:] <= upper)


def test_pad_problem_layout(result):
    problem = result.prepared.problem
    padded = pad_problem(problem, 70)
    assert padded.num_frames == 70
    np.testing.assert_array_equal(padded.valid, np.r_[np.ones(60, bool), np.zeros(10, bool)])
    np.testing.assert_array_equal(padded.targets[:60], problem.targets)
    np.testing.assert_array_equal(padded.targets[60:], np.repeat(problem.targets[-1:], 10, 0))
    np.testing.assert_array_equal(padded.q_init, problem.q_init)
    with pytest.raises(ValueError, match="60"):
        pad_problem(problem, 59)


def test_solve_clips_equals_per_clip(retargeter, result, still_results):
    """A clip solved in a batch equals retarget() of it alone, to the bit: every solve runs at
    least two lanes (solve.clip.MIN_LANES), so no lane's arithmetic depends on the batch size.
    Batch sizes 2 and 4, and a filler lane, change nothing."""
    problems = [result.prepared.problem, still_results["t_pose"].prepared.problem]
    length = 64
    padded = [pad_problem(p, length) for p in problems]
    qs, diags = solve_clips(retargeter.keypoints, retargeter.params, retargeter.scene, device_problem(stack_problems(padded)))
    qs4, _ = solve_clips(retargeter.keypoints, retargeter.params, retargeter.scene, device_problem(stack_problems(padded * 2)))
    qs, qs4 = np.asarray(qs), np.asarray(qs4)
    assert qs.shape == (2, length, result.qpos.shape[1])
    np.testing.assert_array_equal(qs, qs4[:2])
    singles = [result, still_results["t_pose"]]
    for b, single in enumerate(singles):
        frames = single.prepared.problem.num_frames
        np.testing.assert_allclose(qs[b, :frames], single.qpos, rtol=0, atol=1e-6)  # float32 -> 64
    # The two clips differ, so the batch did not just repeat one of them.
    assert np.abs(qs[0, :30] - qs[1, :30]).max() > 0.1


def test_device_solver_holds_binding_joint_limits(unconstrained, unconstrained_result):
    """With limits narrowed to +-0.15 rad (the same compiled program: the KeypointModel is a
    traced argument), many joints end at a limit, and every device output is inside the
    float32 limits exactly, with the energy still never increasing (without the constraints,
    whose merit is the energy)."""
    retargeter, result = unconstrained, unconstrained_result
    km = retargeter.keypoints
    lower = np.maximum(np.asarray(km.lower), np.float32(-0.15)).astype(np.float32)
    upper = np.minimum(np.asarray(km.upper), np.float32(0.15)).astype(np.float32)
    narrow = dataclasses.replace(km, lower=jnp.asarray(lower), upper=jnp.asarray(upper))
    problem = result.prepared.problem
    solver = retargeter.clip_solver(problem.num_frames)
    padded = pad_problem(problem, bucket_length(problem.num_frames))
    q, diagnostics = solver(narrow, retargeter.params, retargeter.scene, device_problem(stack_problems([padded] * 2)))
    q = np.asarray(q)[0, : problem.num_frames, 7:]
    diagnostics = {k: np.asarray(v)[0] for k, v in diagnostics.items()}
    assert q.dtype == np.float32
    assert np.all(lower <= q) and np.all(q <= upper)
    at_limit = (q == lower) | (q == upper)
    assert at_limit.any(axis=0).sum() >= 3, "the narrowed limits should bind on several joints"
    energy = np.asarray(diagnostics["energy"])[: problem.num_frames]
    initial = np.asarray(diagnostics["energy_initial"])[: problem.num_frames]
    assert np.all(energy <= initial)


def test_bucket_length():
    for n in (1, 2, 30, 63, 64):
        assert bucket_length(n) == 64
    assert bucket_length(65) == 80
    assert bucket_length(300) == 320
    assert bucket_length(320) == 320
    assert bucket_length(128) == 128 and bucket_length(129) == 160
    sizes = np.array([bucket_length(n) for n in range(1, 5001)])
    frames = np.arange(1, 5001)
    assert np.all(sizes >= frames)
    assert np.all(np.diff(sizes) >= 0), "bucket_length is not monotone"
    long = frames > 64
    assert np.all((sizes[long] - frames[long]) / frames[long] <= 0.25)
    assert np.all(sizes[frames == sizes] == frames[frames == sizes])  # a bucket maps to itself
    # Few programs: at most four bucket sizes per octave.
    assert len(np.unique(sizes[(frames > 1024) & (frames <= 2048)])) <= 4


# ---- retarget_motion -----------------------------------------------------------------------


def test_retarget_motion_scale_and_shape(retargeter, demo, result):
    dof = retargeter.get_robot_dof()
    assert dof == len(retargeter.get_joint_names()) == 29
    scale, qpos = retargeter.retarget_motion(demo)
    assert qpos.shape == (60, 7 + dof)
    # demo_motion knows its height (1.70 m).
    assert scale == pytest.approx(retargeter.robot_height / 1.70)
    known = estimate_source_height(demo, "Head", ["L_Foot", "R_Foot"], 0.12)
    assert known == pytest.approx(1.70)
    assert scale == pytest.approx(retargeter.robot_height / known)
    np.testing.assert_allclose(qpos, result.qpos, rtol=0, atol=1e-7)

    # A bare (T, 22, 3) array has no height: it is estimated from the positions.
    positions = demo.positions
    scale, qpos = retargeter.retarget_motion(positions)
    assert qpos.shape == (60, 7 + dof)
    head, feet = SMPLX.index("Head"), [SMPLX.index("L_Foot"), SMPLX.index("R_Foot")]
    by_hand = np.clip(np.max(positions[:, head, 2] - positions[:, feet, 2].min(axis=1)) + 0.12, 1.4, 2.2)
    bare = as_motion_data(positions, target_names=SMPLX)
    estimated = estimate_source_height(bare, "Head", ["L_Foot", "R_Foot"])
    assert estimated == pytest.approx(by_hand)
    assert scale == pytest.approx(retargeter.robot_height / by_hand)
    _check_limits_and_quaternions(retargeter.model, qpos)


# ---- bad input -----------------------------------------------------------------------------


def test_nan_positions_name_frame_and_joint(retargeter, demo):
    positions = demo.positions.copy()
    positions[17, SMPLX.index("L_Knee"), 1] = np.nan
    with pytest.raises(ValueError, match=r"frame 17.*L_Knee"):
        retargeter.retarget(positions)


def test_wrong_position_shape(retargeter, demo):
    with pytest.raises(ValueError, match=r"\(60, 22, 2\)"):
        retargeter.retarget(demo.positions[..., :2])
    # Too few targets for the profile's 22 source names: the counts are named.
    with pytest.raises(ValueError, match=r"22 target names for 10 targets"):
        retargeter.retarget(demo.positions[:, :10])


def test_unknown_target_in_joint_mapping(profile):
    mapping = {**profile["joint_mapping"], "Tail_Tip": "pelvis"}
    with pytest.raises(ValueError, match="Tail_Tip"):
        from_profile(profile, joint_mapping=mapping)


def test_robot_body_missing_from_model(profile):
    mapping = {**profile["joint_mapping"], "Head": "no_such_head_link"}
    with pytest.raises(ValueError, match="no_such_head_link"):
        from_profile(profile, joint_mapping=mapping)


def test_missing_model_file(profile, tmp_path):
    missing = tmp_path / "nowhere" / "robot.urdf"
    with pytest.raises(FileNotFoundError, match=str(missing)):
        from_profile(profile, robot_urdf_path=missing)


def test_unknown_retargeting_setting(profile):
    settings = {**profile["retargeting"], "laplacian_wieght": 3.0}
    with pytest.raises(ValueError, match="laplacian_wieght"):
        from_profile(profile, retargeting=settings)
