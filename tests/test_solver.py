"""The retargeting solver end to end.

On the small test humanoid (small_robot.py; conftest's small_retargeter with hard constraints
and small_unconstrained without), the solver's mechanics: the energy never increases (without
the constraints), the reported energy is the energy of the returned qpos (recomputed in numpy,
robot points by mujoco.mj_kinematics), joint limits and unit quaternions, the device solver
holding narrowed (binding) joint limits, stream = batch, determinism, padding (a clip and the
same clip cut short, in one batch), solve_clips = retarget() per clip at batch sizes 2 and 4,
and buckets.

On the shipped G1 (conftest's g1_retargeter), what is about the G1 and its profile: tracking of
still poses, a clip lying on the floor starts above it, retarget_motion's scale, and clear
errors for bad input.

Every clip here is at most 64 frames, the 64-frame bucket, so the G1 tests share one compiled
solver; the small humanoid compiles its 64-frame solver with and without constraints, the
streamed per-frame solve and a batch of four (solve_clips).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from quality_tolerances import problem_first_frames

from omniretarget_jax import mesh
from omniretarget_jax.body.names import SMPLX_BODY_JOINTS
from omniretarget_jax.demo import demo_motion, standing, t_pose
from omniretarget_jax.metrics import evaluator_from_profile
from omniretarget_jax.motion import as_motion_data, estimate_source_height
from omniretarget_jax.retargeter import from_profile
from omniretarget_jax.solve.buckets import pad_problem, stack_problems
from omniretarget_jax.solve.clip import solve_clips
from omniretarget_jax.solve.device_rows import bucket_length
from omniretarget_jax.solve.frame import EXTRA_ITERATIONS

SMPLX = list(SMPLX_BODY_JOINTS)


@pytest.fixture(scope="module")
def demo():
    return demo_motion(duration=2.0)


@pytest.fixture(scope="module")
def result(small_retargeter, demo):
    return small_retargeter.retarget(demo)


@pytest.fixture(scope="module")
def lying_result(small_retargeter, demo):
    """The demo clip lying on its back: the first frame starts upright (prepare's initial guess
    keeps the source's yaw only), far from its solution."""
    return small_retargeter.retarget(rotated(demo, "y", -90))


@pytest.fixture(scope="module")
def unconstrained_result(small_unconstrained, demo):
    return small_unconstrained.retarget(demo)


@pytest.fixture(scope="module")
def g1_still_results(g1_retargeter):
    return {"t_pose": g1_retargeter.retarget(t_pose()), "standing": g1_retargeter.retarget(standing())}


def rotated(motion, axis: str, degrees: float, lift: float = 0.05):
    """motion rotated about the world axis, its lowest point then at z = lift."""
    positions = Rotation.from_euler(axis, degrees, degrees=True).apply(motion.positions.reshape(-1, 3))
    positions = positions.reshape(motion.positions.shape)
    positions[..., 2] -= positions[..., 2].min() - lift
    return dataclasses.replace(motion, positions=positions)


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
    c = retargeter.settings.solve
    points = robot_points(retargeter, qpos)
    laplacian = mesh.laplacian_energy(problem.frame_laplacian_sqrt(), points, problem.targets)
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


# ---- the small humanoid: energy and diagnostics ---------------------------------------------


def test_energy_never_increases(small_unconstrained, unconstrained_result):
    """Without constraints a kept step lowers E (with hard constraints it lowers the merit
    E + psi, and E may rise where a constraint pushes)."""
    retargeter, result = small_unconstrained, unconstrained_result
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
    most = retargeter.settings.solve.iterations + EXTRA_ITERATIONS  # a frame's iterations, and more while violated
    assert 0 < accepted[0] <= retargeter.settings.solve.first_frame_iterations + most  # two passes
    assert np.all((accepted[1:] >= 0) & (accepted[1:] <= most))
    np.testing.assert_array_equal(accepted > 0, lower)  # a kept step is a decrease


def test_reported_energy_is_energy_of_returned_qpos(small_retargeter, result):
    """Diagnostics' final energy equals the energy recomputed on the host at the output."""
    recomputed = host_energy(small_retargeter, result)
    np.testing.assert_allclose(result.diagnostics["energy"], recomputed, rtol=2e-3, atol=1e-6)


# ---- the small humanoid: joint limits ------------------------------------------------------


def _check_limits_and_quaternions(model, qpos):
    ranges = np.asarray(model.jnt_range[1:], dtype=np.float64)  # float64, joints in qpos order
    assert np.all(model.jnt_limited[1:])
    assert np.all(ranges[:, 0] <= qpos[:, 7:]), "joint below its lower limit"
    assert np.all(qpos[:, 7:] <= ranges[:, 1]), "joint above its upper limit"
    np.testing.assert_allclose(np.linalg.norm(qpos[:, 3:7], axis=1), 1.0, rtol=0, atol=1e-9)
    assert np.all(np.isfinite(qpos))


def test_joint_limits_and_unit_quaternions(small_retargeter, result, unconstrained_result):
    model = small_retargeter.model
    assert result.qpos.shape == (60, 7 + small_retargeter.get_robot_dof())
    assert result.qpos.dtype == np.float64
    for r in (result, unconstrained_result):
        _check_limits_and_quaternions(model, r.qpos)


def test_device_solver_holds_binding_joint_limits(small_unconstrained, unconstrained_result):
    """With limits narrowed to +-0.15 rad (the same compiled program: the KeypointModel is a
    traced argument), several joints end at a limit, and every device output is inside the
    float32 limits exactly, with the energy still never increasing (without the constraints,
    whose merit is the energy)."""
    retargeter, result = small_unconstrained, unconstrained_result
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


# ---- the small humanoid: stream, determinism, padding, batches -------------------------------


@pytest.mark.parametrize("clip", ["demo", "lying"])
def test_stream_equals_batch(small_retargeter, demo, result, lying_result, clip):
    """retarget_stream's frames are retarget()'s, also where the first frame needs its
    first_frame_iterations (the lying clip)."""
    motion, result = (demo, result) if clip == "demo" else (rotated(demo, "y", -90), lying_result)
    if clip == "lying":  # more steps kept on the first frame than any other frame may take
        assert result.diagnostics["accepted"][0] > small_retargeter.settings.solve.iterations + EXTRA_ITERATIONS
    rows = list(small_retargeter.retarget_stream(motion))
    assert len(rows) == result.qpos.shape[0]
    stream = np.stack(rows)
    assert stream.shape == result.qpos.shape
    # Measured difference: 0 (bitwise equal on CPU).
    np.testing.assert_allclose(stream, result.qpos, rtol=0, atol=1e-4)


def test_retarget_solves_through_the_batch_engines_launch(small_retargeter, demo, result, monkeypatch):
    """retarget() puts its clip on the device as a batch of the converter's (BatchSolver.launch:
    the same stacking, program and call), MIN_LANES lanes of its bucket, on one device."""
    from omniretarget_jax.batch import BatchSolver
    from omniretarget_jax.solve.clip import MIN_LANES

    launched = []
    launch = BatchSolver.launch

    def recorded(self, problems, length, batch):
        launched.append((self, len(problems), length, batch))
        return launch(self, problems, length, batch)

    monkeypatch.setattr(BatchSolver, "launch", recorded)
    again = small_retargeter.retarget(demo)
    assert launched == [(small_retargeter.solver, 1, bucket_length(len(result.qpos)), MIN_LANES)]
    assert len(small_retargeter.solver.devices) == 1
    np.testing.assert_array_equal(again.qpos, result.qpos)


def test_two_runs_give_the_same_result(small_retargeter, demo, result):
    again = small_retargeter.retarget(demo)
    np.testing.assert_allclose(again.qpos, result.qpos, rtol=0, atol=1e-7)
    for key, value in result.diagnostics.items():
        np.testing.assert_allclose(again.diagnostics[key], value, rtol=0, atol=1e-7)


def solve_padded(retargeter, problems, length):
    """(qpos (B, length, nq), diagnostics (B, length)) of retargeter's compiled solver of the
    length bucket, for the problems padded to length, as numpy arrays."""
    solver = retargeter.clip_solver(length)
    assert bucket_length(length) == length
    q, d = solver(retargeter.keypoints, retargeter.params, retargeter.scene, device_problem(stack_problems([pad_problem(p, length) for p in problems])))
    return np.asarray(q), {k: np.asarray(v) for k, v in d.items()}


def _check_padded_frames(q, diagnostics, num_frames):
    """Frames past num_frames repeat the last configuration and report zeros."""
    np.testing.assert_array_equal(q[num_frames:], np.repeat(q[num_frames - 1 : num_frames], len(q) - num_frames, 0))
    for key, value in diagnostics.items():
        np.testing.assert_array_equal(value[num_frames:], 0, err_msg=key)


def test_padding_does_not_change_results(small_retargeter, result):
    """A clip gives the same frames padded by 4 frames (to its 64-frame bucket, as retarget()
    pads it) and, cut to 40 frames, by 24 in the same lane batch; padded frames repeat the last
    configuration and report zeros."""
    problem = result.prepared.problem
    num_frames, short = problem.num_frames, 40
    assert bucket_length(num_frames) == 64 > num_frames  # the demo clip is really padded (60 -> 64)
    q, d = solve_padded(small_retargeter, [problem, problem_first_frames(problem, short)], 64)
    # retarget() is this solve, finished in float64; on the device (float32) joint limits hold.
    assert q.dtype == np.float32
    np.testing.assert_allclose(result.qpos, q[0, :num_frames], rtol=0, atol=1e-5)
    lower, upper = np.asarray(small_retargeter.keypoints.lower), np.asarray(small_retargeter.keypoints.upper)
    assert np.all(lower <= q[0, :, 7:]) and np.all(q[0, :, 7:] <= upper)
    # Cut short: its frames are the whole clip's (the solve runs forward in time).
    np.testing.assert_allclose(q[1, :short], q[0, :short], rtol=0, atol=1e-6)
    for key in d:
        np.testing.assert_allclose(d[key][1, :short], d[key][0, :short], rtol=1e-5, atol=1e-7, err_msg=key)
    _check_padded_frames(q[0], {k: v[0] for k, v in d.items()}, num_frames)
    _check_padded_frames(q[1], {k: v[1] for k, v in d.items()}, short)
    # The clip moves after the cut, so the cut clip's padded frames are not the whole clip's.
    assert np.abs(q[1, short:num_frames] - q[0, short:num_frames]).max() > 0.01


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


def test_solve_clips_equals_per_clip(small_retargeter, result):
    """A clip solved in a batch equals retarget() of it alone, to the bit: every solve runs at
    least two lanes (solve.clip.MIN_LANES), so no lane's arithmetic depends on the batch size.
    Batch sizes 2 (retarget()'s compiled solver) and 4 (solve_clips) change nothing."""
    rt = small_retargeter
    singles = [result, rt.retarget(t_pose())]  # another clip of the same bucket
    problems = [pad_problem(s.prepared.problem, 64) for s in singles]
    qs, _ = solve_padded(rt, [s.prepared.problem for s in singles], 64)
    qs4, _ = solve_clips(rt.keypoints, rt.params, rt.scene, device_problem(stack_problems(problems * 2)))
    qs4 = np.asarray(qs4)
    assert qs.shape == (2, 64, result.qpos.shape[1]) and qs4.shape == (4, *qs.shape[1:])
    np.testing.assert_array_equal(qs, qs4[:2])
    np.testing.assert_array_equal(qs, qs4[2:])
    for b, single in enumerate(singles):
        frames = single.prepared.problem.num_frames
        np.testing.assert_allclose(qs[b, :frames], single.qpos, rtol=0, atol=1e-6)  # float32 -> 64
    # The two clips differ, so the batch did not just repeat one of them.
    assert np.abs(qs[0, :30] - qs[1, :30]).max() > 0.1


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


# ---- the G1: tracking, the floor, retarget_motion ------------------------------------------


@pytest.mark.parametrize("pose", ["t_pose", "standing"])
def test_g1_tracks_still_poses(g1_retargeter, g1_still_results, pose):
    r = g1_still_results[pose]
    points = robot_points(g1_retargeter, r.qpos)
    targets = r.prepared.problem.targets
    assert points.shape == targets.shape
    distance = np.linalg.norm(points - targets, axis=-1)
    # Measured: t_pose mean 1.3 cm, max 3.9 cm; standing mean 1.4 cm, max 2.3 cm.
    assert distance.mean() <= 0.04, f"mean tracking error {distance.mean():.4f} m"
    assert distance.max() <= 0.10, f"largest tracking error {distance.max():.4f} m"
    # Scaled onto the robot: the source was scaled to the robot's height.
    assert r.scale == pytest.approx(g1_retargeter.robot_height / r.prepared.source_height)
    _check_limits_and_quaternions(g1_retargeter.model, r.qpos)


def test_a_g1_clip_that_starts_lying_on_the_floor_starts_above_it(g1_retargeter, g1_profile):
    """The first frame's second pass (solve.clip.solve_clip) constrains the spheres near the
    ground at the first pass's solution: lying down, the torso was not among the candidates at
    the initial guess and ended the first frame 9 mm in the floor with one pass."""
    result = g1_retargeter.retarget(rotated(standing(40), "y", -90))
    depth = evaluator_from_profile(g1_retargeter, g1_profile).evaluate(result, clip="lying").per_frame["penetration_depth_m"]
    assert np.max(depth) <= 0.002, np.round(depth[:5], 4)


def test_g1_retarget_motion_scale_and_shape(g1_retargeter, demo):
    retargeter = g1_retargeter
    dof = retargeter.get_robot_dof()
    assert dof == len(retargeter.get_joint_names()) == 29
    scale, qpos = retargeter.retarget_motion(demo)
    assert qpos.shape == (60, 7 + dof)
    # demo_motion knows its height (1.70 m).
    assert scale == pytest.approx(retargeter.robot_height / 1.70)
    known = estimate_source_height(demo, "Head", ["L_Foot", "R_Foot"], 0.12)
    assert known == pytest.approx(1.70)
    assert scale == pytest.approx(retargeter.robot_height / known)
    np.testing.assert_allclose(qpos, retargeter.retarget(demo).qpos, rtol=0, atol=1e-7)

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


# ---- the G1: bad input ---------------------------------------------------------------------


def test_nan_positions_name_frame_and_joint(g1_retargeter, demo):
    positions = demo.positions.copy()
    positions[17, SMPLX.index("L_Knee"), 1] = np.nan
    with pytest.raises(ValueError, match=r"frame 17.*L_Knee"):
        g1_retargeter.retarget(positions)


def test_wrong_position_shape(g1_retargeter, demo):
    with pytest.raises(ValueError, match=r"\(60, 22, 2\)"):
        g1_retargeter.retarget(demo.positions[..., :2])
    # Too few targets for the profile's 22 source names: the counts are named.
    with pytest.raises(ValueError, match=r"22 target names for 10 targets"):
        g1_retargeter.retarget(demo.positions[:, :10])


def test_unknown_target_in_joint_mapping(g1_profile):
    mapping = {**g1_profile.joint_mapping, "Tail_Tip": "pelvis"}
    with pytest.raises(ValueError, match="Tail_Tip"):
        from_profile(g1_profile, joint_mapping=mapping)


def test_robot_body_missing_from_model(g1_profile):
    mapping = {**g1_profile.joint_mapping, "Head": "no_such_head_link"}
    with pytest.raises(ValueError, match="no_such_head_link"):
        from_profile(g1_profile, joint_mapping=mapping)


def test_missing_model_file(g1_profile, tmp_path):
    missing = tmp_path / "nowhere" / "robot.urdf"
    with pytest.raises(FileNotFoundError, match=str(missing)):
        from_profile(g1_profile, robot_urdf_path=missing)


def test_unknown_retargeting_setting(g1_profile):
    settings = {**g1_profile.retargeting.to_flat_dict(), "laplacian_wieght": 3.0}
    with pytest.raises(ValueError, match="laplacian_wieght"):
        from_profile(g1_profile, retargeting=settings)
