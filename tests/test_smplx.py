"""SMPL-X: model-file loading, JAX skeleton FK, and the "smplx" data source (all its forms).

Everything runs on a synthetic model file (tests/smplx_synthetic.py) with the real key layout;
the real SMPL-X model is licensed and never used here.
"""

from __future__ import annotations

import pickle
import re
import sys
import types
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from conftest import shared_path
from omniretarget_jax.body.names import SMPLX_BODY_JOINTS
from omniretarget_jax.body.skeleton import (
    forward_kinematics,
    full_pose,
    rest_joints,
    rodrigues,
    skeleton_from_model,
    world_orientations,
)
from omniretarget_jax.body.smplx_model import load_smplx_model, rest_height
from omniretarget_jax.data_sources import create_data_source, registered_sources
from omniretarget_jax.data_sources.smplx import SmplxDataSource
from omniretarget_jax.utils import load_smplx_trajectory
from smplx_synthetic import (
    HEIGHT_SCALE_PER_BETA0,
    REST_HEIGHT,
    SMPLX_PARENTS,
    synthetic_rest_joints,
    write_synthetic_smplx_model,
)

L_ELBOW, L_WRIST, HEAD = 18, 20, 15
T = 4  # frames of the synthetic clips: FK calls share one shape, so they compile once


# ---------------------------------------------------------------------------------------------
# fixtures and helpers


@pytest.fixture(scope="session")
def model_dir(tmp_path_factory) -> Path:
    """A directory holding a synthetic SMPLX_NEUTRAL.npz (10 shape + 10 expression)."""
    directory = tmp_path_factory.mktemp("smplx_model")
    write_synthetic_smplx_model(directory)
    return directory


@pytest.fixture(scope="session")
def model(model_dir):
    return load_smplx_model(model_dir)


@pytest.fixture(scope="session")
def skeleton(model):
    return skeleton_from_model(model)


def zero_pose(num_frames: int = T) -> np.ndarray:
    return np.zeros((num_frames, 55, 3))


def fk(skeleton, pose, betas=None, trans=None, expression=None):
    """forward_kinematics with betas (10,) and trans (T, 3) always given (one compiled shape)."""
    betas = np.zeros(10) if betas is None else betas
    trans = np.zeros((pose.shape[0], 3)) if trans is None else trans
    return forward_kinematics(skeleton, pose, betas, trans, expression)


def write_stageii(path: Path, num_frames: int = T, seed: int = 0, **overrides) -> Path:
    """An AMASS-like stage-ii .npz with the real file's keys; overrides replace or drop (None)."""
    rng = np.random.default_rng(seed)
    root = np.tile([np.pi / 2, 0.0, 0.0], (num_frames, 1))  # AMASS: body +Y up -> world +Z up
    parts = {
        "root_orient": root,
        "pose_body": rng.normal(0.0, 0.1, (num_frames, 63)),
        "pose_jaw": np.zeros((num_frames, 3)),
        "pose_eye": np.zeros((num_frames, 6)),
        "pose_hand": rng.normal(0.0, 0.1, (num_frames, 90)),
    }
    data = {
        "gender": np.array("neutral"),
        "surface_model_type": np.array("smplx"),
        "mocap_frame_rate": np.array(120.0),
        "mocap_time_length": np.array(num_frames / 120.0),
        "trans": np.tile([0.1, 0.2, 0.9], (num_frames, 1)),
        "poses": np.concatenate(list(parts.values()), axis=1),
        "betas": rng.normal(0.0, 0.5, 16),
        "num_betas": np.array(16),
        **parts,
    }
    for key, value in overrides.items():
        if value is None:
            data.pop(key, None)
        else:
            data[key] = value
    np.savez(path, **data)
    return path


def reference_fk(rest: np.ndarray, pose: np.ndarray, trans: np.ndarray):
    """Independent numpy/scipy FK, one joint at a time: positions (T, 55, 3), quats wxyz."""
    num_frames = pose.shape[0]
    world = [None] * 55
    positions = np.zeros((num_frames, 55, 3))
    for joint in range(55):
        local = Rotation.from_rotvec(pose[:, joint])
        parent = SMPLX_PARENTS[joint]
        if joint == 0:
            world[0] = local
            positions[:, 0] = rest[0]
        else:
            world[joint] = world[parent] * local
            bone = rest[joint] - rest[parent]
            positions[:, joint] = positions[:, parent] + world[parent].apply(bone)
    quats = np.stack([w.as_quat(scalar_first=True) for w in world], axis=1)
    return positions + trans[:, None, :], quats


def same_rotation(q: np.ndarray, r: np.ndarray, atol: float) -> None:
    """Unit quaternions (..., 4) equal up to sign."""
    dot = np.abs(np.sum(q * r, axis=-1))
    np.testing.assert_allclose(dot, 1.0, atol=atol)


# ---------------------------------------------------------------------------------------------
# model file


def test_model_file_layout(model_dir, model):
    with np.load(model_dir / "SMPLX_NEUTRAL.npz") as data:
        shapes = {key: data[key].shape for key in data.files}
        assert data["kintree_table"][0, 0] == 4294967295
    assert shapes["v_template"] == (10475, 3)
    assert shapes["f"] == (20908, 3)
    assert shapes["shapedirs"] == (10475, 3, 20)
    assert shapes["posedirs"] == (10475, 3, 486)
    assert shapes["J_regressor"] == (55, 10475)
    assert shapes["kintree_table"] == (2, 55)
    assert shapes["weights"] == (10475, 55)
    assert shapes["hands_componentsl"] == shapes["hands_componentsr"] == (45, 45)
    assert shapes["hands_meanl"] == shapes["hands_meanr"] == (45,)
    assert (model.num_betas, model.num_expression_coeffs, model.num_joints) == (10, 10, 55)
    assert model.parents[0] == -1 and list(model.parents) == [-1] + list(SMPLX_PARENTS[1:])
    assert model.gender == "neutral"


def test_model_300_betas_split_and_padding(tmp_path):
    path = write_synthetic_smplx_model(tmp_path, num_betas=300)
    model = load_smplx_model(path)  # a direct file path works too
    assert (model.num_betas, model.num_expression_coeffs) == (300, 100)
    with np.load(path) as data:
        np.testing.assert_array_equal(model.exprdirs, data["shapedirs"][:, :, 300:])
    skeleton = skeleton_from_model(model)
    betas16 = np.linspace(-1.0, 1.0, 16)  # like AMASS's 16 betas: zero-padded to 300
    padded = np.zeros(300)
    padded[:16] = betas16
    expected = model.j_regressor @ (model.v_template + model.shapedirs @ padded)
    np.testing.assert_allclose(rest_joints(skeleton, betas16), expected, atol=1e-5)


def test_missing_model_file_names_directory_and_files(tmp_path):
    with pytest.raises(FileNotFoundError) as info:
        load_smplx_model(tmp_path, "male")
    message = str(info.value)
    assert str(tmp_path) in message and "SMPLX_MALE.npz" in message and "SMPLX_MALE.pkl" in message


def test_model_missing_key_and_chumpy_pkl(tmp_path):
    with np.load(write_synthetic_smplx_model(tmp_path / "full")) as data:
        arrays = {key: data[key] for key in data.files if key != "J_regressor"}
    np.savez(tmp_path / "SMPLX_NEUTRAL.npz", **arrays)
    with pytest.raises(ValueError, match=r"SMPLX_NEUTRAL\.npz.*'J_regressor'"):
        load_smplx_model(tmp_path)

    # A python-2 era .pkl holding chumpy objects: a clear error telling to convert to .npz.
    fake = types.ModuleType("chumpy")
    fake.Ch = type("Ch", (), {"__module__": "chumpy"})
    sys.modules["chumpy"] = fake
    try:
        payload = pickle.dumps({"v_template": fake.Ch()}, protocol=2)
    finally:
        del sys.modules["chumpy"]
    pkl = tmp_path / "chumpy" / "SMPLX_FEMALE.pkl"
    pkl.parent.mkdir()
    pkl.write_bytes(payload)
    with pytest.raises(ValueError, match=r"SMPLX_FEMALE\.pkl.*chumpy.*\.npz"):
        load_smplx_model(pkl.parent, "female")


# ---------------------------------------------------------------------------------------------
# skeleton FK


def test_rest_pose_gives_known_rest_joints(skeleton):
    joints, quats = fk(skeleton, zero_pose())
    rest = np.broadcast_to(synthetic_rest_joints(), (T, 55, 3))
    np.testing.assert_allclose(joints, rest, atol=1e-6)
    np.testing.assert_allclose(quats, np.broadcast_to([1.0, 0.0, 0.0, 0.0], (T, 55, 4)), atol=1e-7)


def test_betas_change_rest_joints_as_regressor_predicts(model, skeleton):
    betas = np.random.default_rng(1).normal(0.0, 1.0, 10)
    expected = model.j_regressor @ (model.v_template + model.shapedirs @ betas)
    np.testing.assert_allclose(rest_joints(skeleton, betas), expected, atol=1e-5)
    joints, _ = fk(skeleton, zero_pose(), betas)
    np.testing.assert_allclose(joints[1], expected, atol=1e-5)
    # betas[0] scales the synthetic body: height and rest joints grow by 1 + 0.1 b.
    assert rest_height(model) == pytest.approx(REST_HEIGHT, abs=1e-9)
    scale = 1.0 + HEIGHT_SCALE_PER_BETA0 * 2.0
    assert rest_height(model, [2.0]) == pytest.approx(REST_HEIGHT * scale, rel=0.02)
    tall = np.asarray(rest_joints(skeleton, jnp.array([2.0])))
    head_to_ankle = tall[HEAD, 1] - tall[7, 1]
    rest = synthetic_rest_joints()
    assert head_to_ankle == pytest.approx((rest[HEAD, 1] - rest[7, 1]) * scale, rel=0.02)


@pytest.mark.parametrize("file_format", ["npz", "pkl"])
def test_dense_and_sparse_regressor_agree(tmp_path, skeleton, file_format):
    path = write_synthetic_smplx_model(tmp_path, sparse_regressor=True, file_format=file_format)
    sparse_model = load_smplx_model(path)
    assert hasattr(sparse_model.j_regressor, "tocsr")  # kept sparse
    sparse_skeleton = skeleton_from_model(sparse_model)
    pose = np.random.default_rng(2).normal(0.0, 0.3, (T, 55, 3))
    betas = np.linspace(-1.0, 1.0, 10)
    dense_joints, _ = fk(skeleton, pose, betas)
    sparse_joints, _ = fk(sparse_skeleton, pose, betas)
    np.testing.assert_allclose(sparse_joints, dense_joints, atol=1e-6)


def test_elbow_rotation_moves_wrist(skeleton):
    rest = synthetic_rest_joints()
    pose = zero_pose()
    pose[1, L_ELBOW] = [0.0, 0.0, np.pi / 2]  # 90 degrees about +z: the forearm +x turns to +y
    joints, quats = fk(skeleton, pose)
    forearm = rest[L_WRIST, 0] - rest[L_ELBOW, 0]  # the T-pose forearm lies along +x
    expected = rest[L_ELBOW] + np.array([0.0, forearm, 0.0])
    np.testing.assert_allclose(joints[1, L_WRIST], expected, atol=1e-6)
    np.testing.assert_allclose(joints[1, L_ELBOW], rest[L_ELBOW], atol=1e-6)
    np.testing.assert_allclose(joints[1, :L_ELBOW], rest[:L_ELBOW], atol=1e-6)
    half = np.sqrt(0.5)
    np.testing.assert_allclose(quats[1, L_WRIST], [half, 0.0, 0.0, half], atol=1e-6)
    np.testing.assert_allclose(joints[0], rest, atol=1e-6)


def test_root_rotates_about_pelvis_rest_joint_then_trans(skeleton):
    rng = np.random.default_rng(3)
    pose = zero_pose()
    pose[:, 0] = rng.normal(0.0, 1.5, (T, 3))
    trans = rng.normal(0.0, 1.0, (T, 3))
    betas = rng.normal(0.0, 1.0, 10)
    joints, quats = fk(skeleton, pose, betas, trans)
    rest = np.asarray(rest_joints(skeleton, betas))
    np.testing.assert_allclose(joints[:, 0], rest[0] + trans, atol=1e-5)
    rotation = Rotation.from_rotvec(pose[:, 0])
    for joint in (HEAD, L_WRIST, 40):
        expected = rotation.apply(rest[joint] - rest[0]) + rest[0] + trans
        np.testing.assert_allclose(joints[:, joint], expected, atol=1e-5)
    same_rotation(np.asarray(quats[:, 0]), rotation.as_quat(scalar_first=True), atol=1e-6)


def test_random_pose_matches_reference_fk(skeleton):
    rng = np.random.default_rng(4)
    pose = rng.normal(0.0, 0.6, (T, 55, 3))
    trans = rng.normal(0.0, 1.0, (T, 3))
    betas = rng.normal(0.0, 1.0, 10)
    joints, quats = fk(skeleton, pose, betas, trans)
    rest = np.asarray(rest_joints(skeleton, betas), np.float64)
    expected, expected_quats = reference_fk(rest, pose, trans)
    np.testing.assert_allclose(joints, expected, atol=1e-5)
    same_rotation(np.asarray(quats, np.float64), expected_quats, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(quats, axis=-1), 1.0, atol=1e-6)
    # World orientations need only the tree, not the shape.
    body = world_orientations(pose, SMPLX_PARENTS[:22])
    same_rotation(np.asarray(body, np.float64), expected_quats[:, :22], atol=1e-5)


def test_rodrigues_safe_at_zero_and_matches_scipy():
    np.testing.assert_allclose(jax.jit(rodrigues)(jnp.zeros(3)), np.eye(3), atol=0)
    grad = jax.jit(jax.grad(lambda w: rodrigues(w).sum()))(jnp.zeros(3))
    assert np.isfinite(grad).all()
    np.testing.assert_allclose(grad, [0.0, 0.0, 0.0], atol=1e-7)  # d(sum R)/dw at 0: K sums to 0
    rotvecs = np.random.default_rng(5).normal(0.0, 1.5, (20, 3))
    rotvecs[0] = [1e-8, 0.0, 0.0]
    expected = Rotation.from_rotvec(rotvecs).as_matrix()
    np.testing.assert_allclose(jax.jit(rodrigues)(rotvecs), expected, atol=1e-6)


def test_full_pose_order():
    num_frames = 2
    parts = {
        "root_orient": np.full((num_frames, 3), 1.0),
        "pose_body": np.full((num_frames, 63), 2.0),
        "pose_jaw": np.full((num_frames, 3), 3.0),
        "pose_eye": np.full((num_frames, 6), 4.0),
        "pose_hand": np.full((num_frames, 90), 5.0),
    }
    pose = np.asarray(full_pose(**parts))
    assert pose.shape == (num_frames, 55, 3)
    expected = [1.0] + [2.0] * 21 + [3.0] + [4.0] * 2 + [5.0] * 30
    np.testing.assert_array_equal(pose[0, :, 0], expected)
    assert np.asarray(full_pose(parts["root_orient"], parts["pose_body"]))[:, 22:].sum() == 0


def test_fk_is_jittable_and_batched(skeleton):
    pose = np.random.default_rng(6).normal(0.0, 0.3, (1, T, 55, 3))  # two leading batch axes
    joints, quats = jax.jit(forward_kinematics)(skeleton, pose, jnp.zeros(10), jnp.zeros((1, T, 3)))
    assert joints.shape == (1, T, 55, 3) and quats.shape == (1, T, 55, 4)
    single, single_quats = fk(skeleton, pose[0])
    np.testing.assert_allclose(joints[0], single, atol=1e-6)
    np.testing.assert_allclose(quats[0], single_quats, atol=1e-6)


# ---------------------------------------------------------------------------------------------
# data source: stage-ii


def test_stageii_body_frame_y_up_maps_to_world_z_up(tmp_path, model_dir):
    """AMASS root_orient of +90 deg about x maps the +Y-up body frame to the +Z-up world."""
    path = write_stageii(
        tmp_path / "stand_stageii.npz",
        pose_body=np.zeros((T, 63)),
        pose_hand=np.zeros((T, 90)),
        poses=None,
        betas=np.zeros(16),
    )
    motion = SmplxDataSource(path, model_directory=model_dir).load()
    rest = synthetic_rest_joints()
    pelvis, head = motion.positions[:, 0], motion.positions[:, HEAD]
    assert (head[:, 2] - pelvis[:, 2] > 0.5).all()
    body_up = rest[HEAD, 1] - rest[0, 1]
    np.testing.assert_allclose(head[:, 2] - pelvis[:, 2], body_up, atol=1e-6)
    np.testing.assert_allclose(pelvis, np.tile(rest[0] + [0.1, 0.2, 0.9], (T, 1)), atol=1e-6)
    # body (x, y, z) -> world (x, -z, y): +Y up becomes +Z up, +Z forward becomes -Y
    hip = rest[1] - rest[0]
    expected_hip = np.tile([hip[0], -hip[2], hip[1]], (T, 1))
    np.testing.assert_allclose(motion.positions[:, 1] - pelvis, expected_hip, atol=1e-6)
    assert motion.human_height == pytest.approx(REST_HEIGHT, abs=1e-6)


def test_stageii_synthetic_clip(tmp_path, model_dir, model, skeleton):
    path = write_stageii(tmp_path / "clip_stageii.npz")
    motion = SmplxDataSource(path, model_directory=model_dir).load()
    assert motion.positions.shape == (T, 22, 3)
    assert motion.target_names == SMPLX_BODY_JOINTS
    assert motion.framerate == 120.0
    with np.load(path) as data:
        betas = data["betas"][:10]  # the model's 10 of the file's 16
        pose = data["poses"].reshape(T, 55, 3)
        trans = data["trans"]
    expected, quats = fk(skeleton, pose, betas, trans)
    np.testing.assert_allclose(motion.positions, expected[:, :22], atol=1e-6)
    np.testing.assert_allclose(motion.metadata["joint_orientations"], quats[:, :22], atol=1e-6)
    np.testing.assert_allclose(motion.metadata["betas"], betas)
    np.testing.assert_allclose(motion.root_translations, expected[:, 0], atol=1e-6)
    np.testing.assert_allclose(motion.root_orientations, quats[:, 0], atol=1e-6)
    np.testing.assert_allclose(motion.metadata["trans"], trans)
    assert motion.human_height == pytest.approx(rest_height(model, betas))
    assert motion.metadata["gender"] == "neutral"

    # The separate pose keys give the same joints as `poses`; betas override; names override.
    split = write_stageii(tmp_path / "split_stageii.npz", poses=None)
    names = [f"j{i}" for i in range(22)]
    other = SmplxDataSource(split, model_directory=model_dir, target_names_override=names).load()
    np.testing.assert_allclose(other.positions, motion.positions, atol=1e-6)
    assert other.target_names == tuple(names)
    zero = SmplxDataSource(path, model_directory=model_dir, betas=[0.0] * 10).load()
    assert zero.human_height == pytest.approx(REST_HEIGHT, abs=1e-6)
    np.testing.assert_allclose(zero.metadata["betas"], np.zeros(10))


def test_stageii_real_amass_file(model_dir):
    path = shared_path("smplx", "cmu_140_02_stageii.npz")
    motion = create_data_source("smplx", path, {"model_directory": str(model_dir)}).load()
    assert motion.positions.shape == (937, 22, 3)
    assert motion.framerate == 120.0
    assert np.isfinite(motion.positions).all()
    orientations = motion.metadata["joint_orientations"]
    assert orientations.shape == (937, 22, 4)
    np.testing.assert_allclose(np.linalg.norm(orientations, axis=-1), 1.0, atol=1e-5)
    # The clip gets up from the floor: head above pelvis in +Z on most frames, standing at the end.
    head_above = motion.positions[:, HEAD, 2] - motion.positions[:, 0, 2]
    assert (head_above > 0).mean() > 0.75  # about 85%: the first frames lie flat, head level
    assert head_above[-100:].min() > 0.4
    # The synthetic model has 10 shape components: the first 10 of the file's 16 betas are used.
    with np.load(path) as data:
        np.testing.assert_allclose(motion.metadata["betas"], data["betas"][:10])
        np.testing.assert_allclose(motion.metadata["trans"], data["trans"])
    assert 1.0 < motion.human_height < 2.5
    assert motion.metadata["file_gender"] == "neutral"


def test_stageii_gender_choice(tmp_path):
    directory = tmp_path / "models"
    write_synthetic_smplx_model(directory, "NEUTRAL")
    write_synthetic_smplx_model(directory, "MALE", seed=1)
    path = write_stageii(tmp_path / "male_stageii.npz", gender=np.array("male"))
    with pytest.warns(UserWarning, match="male"):
        neutral = SmplxDataSource(path, model_directory=directory).load()
    assert neutral.metadata["gender"] == "neutral"
    assert neutral.metadata["file_gender"] == "male"
    auto = SmplxDataSource(path, model_directory=directory, gender="auto").load()
    assert auto.metadata["gender"] == "male"
    assert Path(auto.metadata["model_path"]).name == "SMPLX_MALE.npz"
    female = write_stageii(tmp_path / "female_stageii.npz", gender=np.array("female"))
    with pytest.warns(UserWarning, match="fitted with the female SMPL-X model"):
        fallback = SmplxDataSource(female, model_directory=directory, gender="auto").load()
    assert fallback.metadata["gender"] == "neutral"
    with pytest.raises(FileNotFoundError, match="SMPLX_FEMALE.npz"):
        SmplxDataSource(path, model_directory=directory, gender="female").load()
    with pytest.raises(ValueError, match="unknown gender"):
        SmplxDataSource(path, gender="other")


# ---------------------------------------------------------------------------------------------
# data source: joint-position forms and the old helper


def test_npy_joint_positions(tmp_path):
    positions = np.random.default_rng(7).normal(0.0, 1.0, (5, 24, 3))
    path = tmp_path / "trajectory.npy"
    np.save(path, positions)
    motion = SmplxDataSource(path).load()
    np.testing.assert_allclose(motion.positions, positions)
    assert motion.target_names[:22] == SMPLX_BODY_JOINTS
    assert motion.target_names[22:] == ("joint_22", "joint_23")
    assert motion.framerate == 30.0
    renamed = SmplxDataSource(path, target_names_override=[f"t{i}" for i in range(24)]).load()
    assert renamed.target_names[0] == "t0"
    with pytest.raises(ValueError, match=r"trajectory\.npy.*3 names for 24 joints"):
        SmplxDataSource(path, target_names_override=["a", "b", "c"]).load()
    loaded, orientations = load_smplx_trajectory(path)
    np.testing.assert_allclose(loaded, positions)
    assert orientations is None


def test_npz_global_joint_positions(tmp_path):
    rng = np.random.default_rng(8)
    positions = rng.normal(0.0, 1.0, (6, 22, 3))
    root_orient = rng.normal(0.0, 1.0, (6, 3))
    trans = rng.normal(0.0, 1.0, (6, 3))
    pose = rng.normal(0.0, 0.3, (6, 165))
    pose[:, :3] = root_orient
    path = tmp_path / "global.npz"
    np.savez(path, global_joint_positions=positions, root_orient=root_orient, trans=trans,
             full_pose=pose, mocap_frame_rate=60.0)
    motion = SmplxDataSource(path).load()
    np.testing.assert_allclose(motion.positions, positions)
    assert motion.framerate == 60.0
    expected_root = Rotation.from_rotvec(root_orient).as_quat(scalar_first=True)
    same_rotation(motion.root_orientations, expected_root, 1e-6)
    np.testing.assert_allclose(motion.root_translations, trans)
    np.testing.assert_allclose(motion.metadata["full_pose"], pose)
    _, expected = reference_fk(synthetic_rest_joints(), pose.reshape(6, 55, 3), np.zeros((6, 3)))
    same_rotation(motion.metadata["joint_orientations"], expected[:, :22], 1e-5)

    plain = tmp_path / "plain.npz"
    np.savez(plain, global_joint_positions=positions, framerate=25.0)
    motion = SmplxDataSource(plain).load()
    assert motion.framerate == 25.0 and motion.root_orientations is None
    np.savez(plain, global_joint_positions=positions)
    assert SmplxDataSource(plain).load().framerate == 30.0
    loaded, orientations = load_smplx_trajectory(path)
    np.testing.assert_allclose(loaded, positions)
    assert orientations.shape == (6, 22, 4)


def test_load_smplx_trajectory_stageii(tmp_path, model_dir):
    path = write_stageii(tmp_path / "old_stageii.npz")
    positions, orientations = load_smplx_trajectory(path, model_directory=model_dir)
    motion = SmplxDataSource(path, model_directory=model_dir).load()
    np.testing.assert_allclose(positions, motion.positions)
    assert orientations.shape == (T, 22, 4)


# ---------------------------------------------------------------------------------------------
# bad input: each error names the file and the problem


def bad_cases(tmp_path: Path) -> list[tuple[Path, str]]:
    cases = []

    def npy(name, array, match):
        path = tmp_path / name
        np.save(path, array)
        cases.append((path, match))

    def npz(name, match, **arrays):
        path = tmp_path / name
        np.savez(path, **arrays)
        cases.append((path, match))

    good = np.zeros((4, 22, 3))
    npy("wrong_shape.npy", np.zeros((4, 22, 2)), r"'positions' must have shape \(T, J, 3\) \(T frames, J joints\), got \(4, 22, 2\)")
    npy("nan.npy", np.where(np.arange(3) == 1, np.nan, good), "NaN or infinite")
    npy("one_frame.npy", np.zeros((1, 22, 3)), "at least 2 frames")
    npy("zero_frames.npy", np.zeros((0, 22, 3)), "at least 2 frames")
    npy("text.npy", np.array(["a", "b"]), "not numeric")
    npz("no_keys.npz", "neither joint positions", other=np.zeros(3))
    with_inf = np.where(np.arange(3) == 2, np.inf, good)
    npz("inf.npz", "NaN or infinite", global_joint_positions=with_inf)
    npz("bad_root.npz", r"'root_orient' must have shape \(4, 3\)", global_joint_positions=good,
        root_orient=np.zeros((4, 4)))
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"this is not a zip archive")
    cases.append((garbage, "cannot read"))
    garbage_npy = tmp_path / "garbage.npy"
    garbage_npy.write_bytes(b"\x93NUMPY broken")
    cases.append((garbage_npy, "cannot read"))
    text = tmp_path / "motion.txt"
    text.write_text("1 2 3")
    cases.append((text, "'smplx' source reads .npy or .npz files, not '.txt'"))
    return cases


def test_an_amc_file_read_as_smplx_names_the_asf_source_and_how_to_choose_it(tmp_path):
    from omniretarget_jax.data_sources.registry import FILE_FORMATS

    path = tmp_path / "07_01.amc"
    path.write_text(":FULLY-SPECIFIED\n")
    with pytest.raises(ValueError) as info:
        SmplxDataSource(path).load()
    message = str(info.value)
    assert str(path) in message and "not '.amc'" in message
    assert "a .amc file is read by the 'asf' source" in message
    assert "--source-config" in message and "--source-type" in message and "--source " in message
    assert sorted(FILE_FORMATS) == registered_sources()
    for kind, (endings, _) in FILE_FORMATS.items():
        assert f"{kind}: {' '.join(endings)}" in message


def test_bad_joint_position_files(tmp_path):
    for path, match in bad_cases(tmp_path):
        with pytest.raises(ValueError) as info:
            SmplxDataSource(path).load()
        assert str(path) in str(info.value), info.value
        assert re.search(match, str(info.value)), (path, info.value)
    with pytest.raises(FileNotFoundError, match="missing.npz"):
        SmplxDataSource(tmp_path / "missing.npz").load()


@pytest.mark.parametrize(
    "overrides, match",
    [
        ({"poses": None, "pose_body": None, "root_orient": None}, "neither joint positions"),
        ({"poses": None, "root_orient": None}, "missing key 'root_orient'"),
        ({"trans": np.zeros((4, 2))}, r"'trans' must have shape \(T, 3\) \(T frames\)"),
        ({"poses": np.zeros((4, 156))}, r"'poses' must have shape \(4, 165\)"),
        ({"trans": np.full((4, 3), np.inf)}, "'trans' has 12 NaN or infinite"),
        ({"poses": np.full((4, 165), np.nan)}, "'poses' has .* NaN"),
        ({"trans": np.zeros((1, 3)), "poses": np.zeros((1, 165))}, "at least 2 frames"),
        ({"surface_model_type": np.array("smplh")}, "only SMPL-X"),
    ],
)
def test_bad_stageii_files(tmp_path, model_dir, overrides, match):
    path = write_stageii(tmp_path / "bad_stageii.npz", **overrides)
    with pytest.raises(ValueError, match=match) as info:
        SmplxDataSource(path, model_directory=model_dir).load()
    assert str(path) in str(info.value)


def test_stageii_without_model_directory(tmp_path):
    path = write_stageii(tmp_path / "clip_stageii.npz")
    with pytest.raises(ValueError, match="model_directory.*SMPLX_NEUTRAL.npz") as info:
        SmplxDataSource(path).load()
    assert str(path) in str(info.value)
    with pytest.raises(FileNotFoundError, match="SMPLX_NEUTRAL.npz"):
        SmplxDataSource(path, model_directory=tmp_path / "empty").load()


# ---------------------------------------------------------------------------------------------
# registry


def test_registry(tmp_path, model_dir):
    assert "smplx" in registered_sources()
    path = write_stageii(tmp_path / "clip_stageii.npz")
    source = create_data_source("smplx", path, {"model_directory": model_dir, "gender": "neutral"})
    assert isinstance(source, SmplxDataSource)
    assert source.load().positions.shape == (T, 22, 3)
    with pytest.raises(ValueError, match=r"unknown options \['model_dir'\]"):
        create_data_source("smplx", path, {"model_dir": model_dir})


# ---------------------------------------------------------------------------------------------
# optional cross-check against the reference implementation (the `smplx` extra)


def test_matches_smplx_package(model_dir, skeleton):
    smplx = pytest.importorskip("smplx")
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(9)
    num_frames = T
    pose = rng.normal(0.0, 0.4, (num_frames, 55, 3))
    betas = rng.normal(0.0, 1.0, 10)
    expression = rng.normal(0.0, 1.0, 10)
    trans = rng.normal(0.0, 1.0, (num_frames, 3))
    reference = smplx.SMPLX(
        model_path=str(model_dir / "SMPLX_NEUTRAL.npz"),
        num_betas=10,
        num_expression_coeffs=10,
        use_pca=False,
        flat_hand_mean=True,
        batch_size=num_frames,
    )

    def tensor(array):
        return torch.tensor(np.asarray(array), dtype=torch.float32)

    with torch.no_grad():
        output = reference(
            betas=tensor(np.tile(betas, (num_frames, 1))),
            expression=tensor(np.tile(expression, (num_frames, 1))),
            global_orient=tensor(pose[:, 0]),
            body_pose=tensor(pose[:, 1:22].reshape(num_frames, -1)),
            jaw_pose=tensor(pose[:, 22]),
            leye_pose=tensor(pose[:, 23]),
            reye_pose=tensor(pose[:, 24]),
            left_hand_pose=tensor(pose[:, 25:40].reshape(num_frames, -1)),
            right_hand_pose=tensor(pose[:, 40:55].reshape(num_frames, -1)),
            transl=tensor(trans),
        )
    joints, _ = fk(skeleton, pose, betas, trans, expression)
    np.testing.assert_allclose(joints, output.joints[:, :55].numpy(), atol=1e-5)
