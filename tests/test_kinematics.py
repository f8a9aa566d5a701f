"""Keypoint kinematics: points, body poses and joint frames against mujoco.mj_kinematics, analytic Jacobians against
central finite differences through retract, model-building errors, retract/difference.

The comparisons run in float64 (jax.enable_x64 as a context manager, so the rest of the test
session stays float32); the KeypointModel is built inside the context so that its arrays keep
the model's float64 numbers. One float32 comparison covers the solver's own precision.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from conftest import shared_path
from humanoid_urdf import write_humanoid_urdf

from omniretarget_jax.robot import body_names, joint_info, load_robot_config, load_robot_model
from omniretarget_jax.robot.kinematics import body_poses, forward, make_keypoint_model, positions
from omniretarget_jax.solve.frame import difference, retract

# A small MJCF with what the URDF robots lack: slide joints, hinge anchors away from the body
# origin, tilted body frames, non-axis-aligned hinge axes and a body with three joints.
SLIDE_MJCF = """
<mujoco model="slide_test">
  <worldbody>
    <body name="base" pos="0 0 1">
      <freejoint name="root"/>
      <geom type="box" size="0.1 0.1 0.1"/>
      <body name="arm" pos="0.1 0.05 0.2" quat="0.9 0.3 0.2 0.1">
        <joint name="shoulder" type="hinge" axis="0.3 1 0.2" pos="0.02 -0.03 0.05" range="-2 2"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.3" size="0.03"/>
        <body name="slider" pos="0 0 -0.3" euler="0.4 -0.2 0.7">
          <joint name="extend" type="slide" axis="0.2 0.1 1" range="-0.2 0.3"/>
          <geom type="sphere" size="0.04"/>
          <body name="tip" pos="0.05 0 -0.1">
            <joint name="wrist" type="hinge" axis="1 0 0" pos="0 0.04 0" range="-1 1.5"/>
            <geom type="sphere" size="0.02"/>
            <body name="finger" pos="0.03 0.01 -0.05" quat="0.8 0.1 -0.5 0.3">
              <joint name="knuckle" type="hinge" axis="0 0.6 0.8" pos="0.01 0 0.02" range="-1 1"/>
              <joint name="reach" type="slide" axis="1 0.2 0" pos="0 0.02 0" range="-0.1 0.1"/>
              <joint name="twist" type="hinge" axis="0.1 0 1" pos="-0.02 0.01 0" range="-1 1"/>
              <geom type="sphere" size="0.01"/>
            </body>
          </body>
        </body>
      </body>
      <body name="leg" pos="0 -0.1 -0.1">
        <joint name="hip" type="hinge" axis="0 1 0" range="-1.5 1.5"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.4" size="0.04"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""

ROBOTS = ("menagerie_g1", "g1_urdf", "humanoid", "slide_mjcf")
FK_TOL_X64 = 1e-9  # metres; measured ~5e-16
FK_TOL_F32 = 1e-5  # metres; measured ~3e-7 on the Menagerie G1
FD_STEP = 1e-6
JAC_TOL = 1e-6  # measured ~3e-10 (x64, step 1e-6)


def _model_path(name: str, tmp_path_factory) -> str:
    if name == "menagerie_g1":
        return load_robot_config().urdf_path
    if name == "g1_urdf":
        return str(shared_path("robots", "unitree_g1_urdf", "g1_29dof.urdf"))
    directory = tmp_path_factory.mktemp(name)
    if name == "humanoid":
        return str(write_humanoid_urdf(directory))
    path = directory / "slide.xml"
    path.write_text(SLIDE_MJCF)
    return str(path)


class Robot:
    """A loaded model, every non-world body mapped with a random offset, and a jitted batched
    forward in float64."""

    def __init__(self, path: str, seed: int):
        self.model = load_robot_model(path)
        self.names = body_names(self.model)[1:]
        rng = np.random.default_rng(seed)
        self.offsets = rng.uniform(-0.15, 0.15, (len(self.names), 3))
        self.info = joint_info(self.model)
        with jax.enable_x64(True):
            self.km = make_keypoint_model(self.model, self.names, self.offsets)
            self.forward = jax.jit(jax.vmap(forward, in_axes=(None, 0)))
            self.retract = jax.jit(jax.vmap(retract, in_axes=(None, 0)))

    def random_configurations(self, rng, count: int) -> np.ndarray:
        lower = np.where(np.isfinite(self.info.lower), self.info.lower, -np.pi)
        upper = np.where(np.isfinite(self.info.upper), self.info.upper, np.pi)
        quats = rng.normal(size=(count, 4))
        quats /= np.linalg.norm(quats, axis=1, keepdims=True)
        return np.concatenate(
            [rng.uniform(-2.0, 2.0, (count, 3)), quats, rng.uniform(lower, upper, (count, len(lower)))],
            axis=1,
        )

    def mujoco_points(self, q: np.ndarray) -> np.ndarray:
        """Reference: mujoco.mj_kinematics body positions + xmat @ offset (float64 C code)."""
        data = mujoco.MjData(self.model)
        data.qpos[:] = q
        mujoco.mj_kinematics(self.model, data)
        ids = [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, n) for n in self.names]
        rotations = data.xmat[ids].reshape(-1, 3, 3)
        return data.xpos[ids] + np.einsum("kij,kj->ki", rotations, self.offsets)

    @property
    def batch(self) -> int:
        """One batch size for every forward call (the FD stencil's), so each robot compiles once."""
        return 2 * self.model.nv


@pytest.fixture(scope="module")
def robots(tmp_path_factory):
    cache = {}

    def get(name: str) -> Robot:
        if name not in cache:
            cache[name] = Robot(_model_path(name, tmp_path_factory), seed=len(cache) + 1)
        return cache[name]

    return get


@pytest.mark.parametrize("name", ROBOTS)
def test_points_match_mujoco_kinematics(robots, name):
    robot = robots(name)
    rng = np.random.default_rng(10)
    qs = robot.random_configurations(rng, robot.batch)
    with jax.enable_x64(True):
        points, _ = robot.forward(robot.km, jnp.asarray(qs))
        assert points.dtype == jnp.float64
    points = np.asarray(points)
    assert points.shape == (robot.batch, len(robot.names), 3)
    for q, p in zip(qs, points):
        reference = robot.mujoco_points(q)
        np.testing.assert_allclose(p, reference, rtol=0, atol=FK_TOL_X64)


@pytest.mark.parametrize("name", ROBOTS)
def test_body_poses_match_mujoco_kinematics(robots, name):
    """Every body's position and rotation and every joint's anchor and axis (xpos, xmat,
    xanchor, xaxis) against mujoco.mj_kinematics, in float64."""
    robot = robots(name)
    model = robot.model
    with jax.enable_x64(True):
        poses = jax.jit(jax.vmap(body_poses, in_axes=(None, 0)))
        qs = robot.random_configurations(np.random.default_rng(11), 4)
        xpos, xmat, anchors, axes = (np.asarray(a) for a in poses(robot.km.tree, jnp.asarray(qs)))
    data = mujoco.MjData(model)
    for k, q in enumerate(qs):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        np.testing.assert_allclose(xpos[k], data.xpos, rtol=0, atol=FK_TOL_X64)
        np.testing.assert_allclose(xmat[k].reshape(-1, 9), data.xmat, rtol=0, atol=FK_TOL_X64)
        np.testing.assert_allclose(anchors[k], data.xanchor[1:], rtol=0, atol=FK_TOL_X64)
        np.testing.assert_allclose(axes[k], data.xaxis[1:], rtol=0, atol=FK_TOL_X64)


def test_points_match_mujoco_in_float32():
    """The solver's precision: float32 points within 1e-5 m of mj_kinematics (Menagerie G1)."""
    model = load_robot_model(load_robot_config().urdf_path)
    names = body_names(model)[1:]
    rng = np.random.default_rng(3)
    offsets = rng.uniform(-0.15, 0.15, (len(names), 3))
    km = make_keypoint_model(model, names, offsets)
    info = joint_info(model)
    data = mujoco.MjData(model)
    ids = np.asarray(km.body_ids)
    fn = jax.jit(positions)
    for _ in range(3):
        quat = rng.normal(size=4)
        quat /= np.linalg.norm(quat)
        q = np.concatenate([rng.uniform(-2, 2, 3), quat, rng.uniform(info.lower, info.upper)])
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        reference = data.xpos[ids] + np.einsum("kij,kj->ki", data.xmat[ids].reshape(-1, 3, 3), offsets)
        got = fn(km, jnp.asarray(q, jnp.float32))
        assert got.dtype == jnp.float32
        np.testing.assert_allclose(np.asarray(got, np.float64), reference, rtol=0, atol=FK_TOL_F32)


@pytest.mark.parametrize("name", ["menagerie_g1", "humanoid", "slide_mjcf", "g1_urdf"])
def test_jacobian_matches_central_differences(robots, name):
    """All nv columns (base translation, world-frame base rotation, joints) against
    (P(retract(q, +h e_i)) - P(retract(q, -h e_i))) / 2h, at random poses, with offsets."""
    robot = robots(name)
    rng = np.random.default_rng(20)
    nv = robot.model.nv
    steps = np.concatenate([np.eye(nv), -np.eye(nv)]) * FD_STEP  # (2 nv, nv)
    # Joints kept away from the limits so the stencil stays inside them.
    margin = 1e-3
    for q in robot.random_configurations(rng, 2):
        lower, upper = robot.info.lower + margin, robot.info.upper - margin
        q[7:] = np.clip(q[7:], lower, upper)
        with jax.enable_x64(True):
            perturbed = robot.retract(jnp.asarray(q), jnp.asarray(steps))
            points, _ = robot.forward(robot.km, perturbed)
            _, jacobian = robot.forward(robot.km, jnp.asarray(np.repeat(q[None], robot.batch, 0)))
        points = np.asarray(points)
        fd = (points[:nv] - points[nv:]) / (2 * FD_STEP)  # (nv, K, 3)
        fd = np.transpose(fd, (1, 2, 0))  # (K, 3, nv)
        jacobian = np.asarray(jacobian[0])
        assert jacobian.shape == (len(robot.names), 3, nv)
        np.testing.assert_allclose(jacobian[..., :3], fd[..., :3], rtol=0, atol=JAC_TOL)
        np.testing.assert_allclose(jacobian[..., 3:6], fd[..., 3:6], rtol=0, atol=JAC_TOL)
        np.testing.assert_allclose(jacobian[..., 6:], fd[..., 6:], rtol=0, atol=JAC_TOL)
        # Not a vacuous comparison: the rotation and joint columns are far from zero.
        assert np.abs(fd[..., 3:6]).max() > 0.1 and np.abs(fd[..., 6:]).max() > 0.1


@pytest.mark.parametrize("name", ROBOTS)
def test_jacobian_matches_mj_jac(robots, name):
    """A second, independent reference: MuJoCo's mj_jac at each mapped point. Its free-joint
    angular columns act on the body-frame angular velocity, so ours (world frame) are
    J_mj[:, 3:6] @ R_base^T; all other columns are equal."""
    robot = robots(name)
    model = robot.model
    q = robot.random_configurations(np.random.default_rng(30), 1)[0]
    with jax.enable_x64(True):
        points, jacobian = robot.forward(robot.km, jnp.asarray(np.repeat(q[None], robot.batch, 0)))
    points, jacobian = np.asarray(points[0]), np.asarray(jacobian[0])
    data = mujoco.MjData(model)
    data.qpos[:] = q
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    base_rotation = _rotation_matrix(q[3:7])
    for k, name_k in enumerate(robot.names):
        body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name_k)
        jacp = np.zeros((3, model.nv))
        mujoco.mj_jac(model, data, jacp, None, points[k], body)
        expected = jacp.copy()
        expected[:, 3:6] = jacp[:, 3:6] @ base_rotation.T
        np.testing.assert_allclose(jacobian[k], expected, rtol=0, atol=1e-9, err_msg=name_k)


def test_unknown_body_name_is_named(robots):
    model = robots("humanoid").model
    with pytest.raises(ValueError, match="no_such_link"):
        make_keypoint_model(model, ["pelvis", "no_such_link"], np.zeros((2, 3)))


def test_default_offsets_are_zero(robots):
    km = make_keypoint_model(robots("humanoid").model, ["pelvis", "left_foot"])
    assert km.offsets.shape == (2, 3)
    np.testing.assert_array_equal(np.asarray(km.offsets), np.zeros((2, 3)))


def _random_q(rng, dof):
    quat = rng.normal(size=4)
    quat /= np.linalg.norm(quat)
    return np.concatenate([rng.normal(size=3), quat, rng.normal(size=dof)])


def _rotation_matrix(quat):
    data = np.zeros(9)
    mujoco.mju_quat2Mat(data, np.asarray(quat, np.float64))
    return data.reshape(3, 3)


def test_retract_difference_round_trip():
    rng = np.random.default_rng(7)
    count, dof = 50, 5
    q_ref = np.stack([_random_q(rng, dof) for _ in range(count)])
    q = np.stack([_random_q(rng, dof) for _ in range(count)])
    dq = rng.normal(size=(count, 6 + dof))
    norms = np.linalg.norm(dq[:, 3:6], axis=1, keepdims=True)
    dq[:, 3:6] *= 2.5 / np.maximum(norms, 2.5)  # rotations up to 2.5 rad (log is unique below pi)
    with jax.enable_x64(True):
        batch_retract = jax.vmap(retract)
        batch_difference = jax.vmap(difference)
        back = np.asarray(batch_retract(jnp.asarray(q_ref), batch_difference(jnp.asarray(q), jnp.asarray(q_ref))))
        again = np.asarray(batch_difference(batch_retract(jnp.asarray(q), jnp.asarray(dq)), jnp.asarray(q)))
    np.testing.assert_allclose(back[:, :3], q[:, :3], atol=1e-12)
    np.testing.assert_allclose(back[:, 7:], q[:, 7:], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(back[:, 3:7], axis=1), 1.0, atol=1e-12)
    for b, a in zip(back, q):  # the same rotation (q and -q are one rotation)
        np.testing.assert_allclose(_rotation_matrix(b[3:7]), _rotation_matrix(a[3:7]), atol=1e-9)
    # And the other way: difference(retract(q, dq), q) = dq.
    np.testing.assert_allclose(again, dq, atol=1e-9)


def test_retract_rotates_in_world_frame():
    """retract's rotation part is exp(w) * quat: R_new = Rot(w) @ R (world frame), checked with
    MuJoCo's own quaternion routines."""
    rng = np.random.default_rng(8)
    q = _random_q(rng, 2)
    w = np.array([0.3, -0.7, 0.2])
    with jax.enable_x64(True):
        new = np.asarray(retract(jnp.asarray(q), jnp.asarray(np.r_[0, 0, 0, w, 0, 0])))
    exp_w = np.zeros(4)
    mujoco.mju_axisAngle2Quat(exp_w, w / np.linalg.norm(w), np.linalg.norm(w))
    expected = _rotation_matrix(exp_w) @ _rotation_matrix(q[3:7])
    np.testing.assert_allclose(_rotation_matrix(new[3:7]), expected, atol=1e-12)


def test_retract_keeps_quaternion_unit():
    rng = np.random.default_rng(9)
    for dtype, tol in ((jnp.float32, 1e-6), (jnp.float64, 1e-12)):
        with jax.enable_x64(dtype == jnp.float64):
            q = jnp.asarray(_random_q(rng, 3), dtype)
            step = jax.jit(retract)
            for _ in range(200):
                q = step(q, jnp.asarray(rng.normal(scale=1.5, size=9), dtype))
                assert abs(float(jnp.linalg.norm(q[3:7])) - 1.0) < tol
            # A zero step changes nothing.
            np.testing.assert_allclose(np.asarray(step(q, jnp.zeros(9, dtype))), np.asarray(q), atol=tol)
