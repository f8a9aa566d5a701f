"""Arrays kept on disk (cache.kept): derived once per key, loaded afterwards, derived
again for another key, another source text or a broken file; the robot's sphere cover, the
quality figures' support points and the Evaluator's collision surface kept that way."""

from __future__ import annotations

import numpy as np
import pytest
from humanoid_urdf import write_humanoid_urdf

from omniretarget_jax import cache
from omniretarget_jax.cache import kept
from omniretarget_jax.metrics import device
from omniretarget_jax.robot import collision
from omniretarget_jax.robot.collision import robot_spheres
from omniretarget_jax.robot import model as robot_model
from omniretarget_jax.robot.model import load_robot_model


@pytest.fixture
def folder(tmp_path, monkeypatch):
    """A geometry folder of the test's own."""
    monkeypatch.setattr(cache, "geometry_folder", lambda: tmp_path / "geometry")
    return tmp_path / "geometry"


def _counted(result: dict):
    calls = []

    def derive():
        calls.append(1)
        return result

    return derive, calls


def test_kept_arrays_are_derived_once_per_key_and_source(folder, tmp_path):
    source = tmp_path / "source.py"
    source.write_text("x = 1\n")
    derive, calls = _counted({"a": np.arange(3.0), "b": np.eye(2, dtype=np.int32)})
    first = kept("thing", [np.ones(2), 0.5], derive, sources=[source])
    second = kept("thing", [np.ones(2), 0.5], derive, sources=[source])
    assert len(calls) == 1 and sorted(second) == ["a", "b"]
    for name in first:
        np.testing.assert_array_equal(first[name], second[name])
        assert first[name].dtype == second[name].dtype
    kept("thing", [np.ones(2), 0.25], derive, sources=[source])  # another key
    kept("thing", [np.ones(2, np.float32), 0.5], derive, sources=[source])  # another dtype
    source.write_text("x = 2\n")
    kept("thing", [np.ones(2), 0.5], derive, sources=[source])  # another source text
    assert len(calls) == 4
    assert len(list(folder.glob("thing-*.npz"))) == 4
    assert not list(folder.glob(".*"))  # no temporaries left


def test_a_broken_kept_file_is_derived_again(folder):
    derive, calls = _counted({"a": np.arange(4)})
    kept("thing", [1], derive)
    (path,) = folder.glob("thing-*.npz")
    path.write_bytes(b"not a zip file")
    np.testing.assert_array_equal(kept("thing", [1], derive)["a"], np.arange(4))
    assert len(calls) == 2
    np.testing.assert_array_equal(np.load(path)["a"], np.arange(4))  # rewritten


def test_robot_spheres_are_loaded_from_disk_in_a_later_call(folder, tmp_path, monkeypatch):
    model = load_robot_model(write_humanoid_urdf(tmp_path / "humanoid"))
    derived = robot_spheres(model)

    def no_cover(*args, **kwargs):
        raise AssertionError("the sphere cover was derived again")

    monkeypatch.setattr(collision, "_cover", no_cover)
    loaded = robot_spheres(model)
    for name in ("body_ids", "centers", "radii", "geom_ids"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(derived, name))
        assert getattr(loaded, name).dtype == getattr(derived, name).dtype
    with pytest.raises(AssertionError, match="derived again"):
        robot_spheres(model, tolerance=0.004)  # other settings: another cover
    model.geom_size[np.flatnonzero(model.geom_type != collision.SPHERE)[0]] *= 1.1
    with pytest.raises(AssertionError, match="derived again"):
        robot_spheres(model)  # another model


def test_support_subset_is_loaded_from_disk_in_a_later_call(folder, monkeypatch):
    rng = np.random.default_rng(0)
    points, radii, bodies = rng.normal(size=(300, 3)), rng.uniform(0, 0.01, 300), rng.integers(1, 4, 300)
    derived = device.support_subset(points, radii, bodies, directions=50)

    def no_directions(n):
        raise AssertionError("the support points were derived again")

    monkeypatch.setattr(device, "unit_sphere_points", no_directions)
    np.testing.assert_array_equal(device.support_subset(points, radii, bodies, directions=50), derived)
    with pytest.raises(AssertionError, match="derived again"):
        device.support_subset(points[::-1].copy(), radii, bodies, directions=50)


def test_arrays_are_derived_where_the_cache_cannot_be_written(tmp_path):
    blocked = tmp_path / "a file, not a folder"
    blocked.write_text("")
    derive, calls = _counted({"a": np.arange(2)})
    for _ in range(2):
        np.testing.assert_array_equal(kept("thing", [1], derive, folder=blocked / "geometry")["a"], np.arange(2))
    assert len(calls) == 2


def test_the_collision_surface_is_loaded_from_disk_in_a_later_call(folder, tmp_path, monkeypatch):
    from omniretarget_jax.metrics import geometry

    model = load_robot_model(write_humanoid_urdf(tmp_path / "humanoid"))
    derived = {spacing: geometry.collision_surface(model, spacing) for spacing in (None, 0.02)}

    def no_points(*args, **kwargs):
        raise AssertionError("the surface was derived again")

    monkeypatch.setattr(geometry, "_support_points", no_points)
    for spacing, surface in derived.items():
        loaded = geometry.collision_surface(model, spacing)
        assert loaded.spacing == spacing
        for name in ("body_ids", "points", "radii", "geom_ids"):
            np.testing.assert_array_equal(getattr(loaded, name), getattr(surface, name))
    with pytest.raises(AssertionError, match="derived again"):
        geometry.collision_surface(model, 0.03)


MESH_MJCF = """
<mujoco model="mesh_robot">
  <asset><mesh name="block" file="block.obj"/></asset>
  <worldbody>
    <body name="base" pos="0 0 1">
      <freejoint/>
      <geom type="mesh" mesh="block"/>
      <body name="arm" pos="0.2 0 0"><joint name="hinge" axis="0 1 0"/><geom type="sphere" size="0.05"/></body>
    </body>
  </worldbody>
</mujoco>
"""


def _block(size: float) -> str:
    corners = [(x, y, z) for x in (0, size) for y in (0, size) for z in (0, size)]
    faces = ["1 3 2", "2 3 4", "5 6 7", "6 8 7", "1 2 5", "2 6 5", "3 7 4", "4 7 8", "1 5 3", "3 5 7", "2 4 6", "4 8 6"]
    return "".join(f"v {x} {y} {z}\n" for x, y, z in corners) + "".join(f"f {f}\n" for f in faces)


def test_the_compiled_robot_model_is_loaded_from_disk_in_a_later_call(folder, tmp_path, monkeypatch):
    """load_robot_model compiles a robot once and keeps its binary model file; a later call
    loads it without compiling, every array equal; an edited robot file or mesh file is compiled
    again, and so is a broken kept file."""
    (tmp_path / "block.obj").write_text(_block(0.1))
    path = tmp_path / "robot.xml"
    path.write_text(MESH_MJCF)
    compiled = []
    compile_spec = robot_model._compile
    monkeypatch.setattr(robot_model, "_compile", lambda spec, where: compiled.append(where) or compile_spec(spec, where))
    first = load_robot_model(path)
    assert len(compiled) == 1 and len(list(folder.glob("robot-*.mjb"))) == 1
    second = load_robot_model(path)
    assert len(compiled) == 1
    for name in ("body_pos", "body_quat", "jnt_axis", "geom_size", "mesh_vert", "qpos0"):
        np.testing.assert_array_equal(getattr(second, name), getattr(first, name), err_msg=name)
    (tmp_path / "block.obj").write_text(_block(0.2))
    assert load_robot_model(path).mesh_vert.max() > first.mesh_vert.max()
    assert len(compiled) == 2
    path.write_text(MESH_MJCF.replace('pos="0.2 0 0"', 'pos="0.3 0 0"'))
    assert load_robot_model(path).body_pos[2, 0] == pytest.approx(0.3)
    assert len(compiled) == 3
    kept_file = robot_model.robot_model_file(path)
    kept_file.write_bytes(b"not a model")
    monkeypatch.chdir(tmp_path)  # MuJoCo logs the broken file in MUJOCO_LOG.TXT here
    assert load_robot_model(path).body_pos[2, 0] == pytest.approx(0.3)
    assert len(compiled) == 4
