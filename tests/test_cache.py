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
