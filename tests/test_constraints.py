"""The per-frame constraints (solve/constraints.py): their Jacobian rows against central finite
differences of g through retract, on the small test humanoid (small_robot.py) with its
collision spheres, sole probes and self pairs, on flat ground and on stairs; and the products
G dq, G^T v, G^T diag(d) G that the solve forms from the shared rows against the dense G.

Float64 (jax.enable_x64 as a context manager, as in test_kinematics), the KeypointModel and the
terrain grid built inside it. g is evaluated by one jitted program per scene, once per
perturbed configuration (op by op, the ~1000 primitives would each compile).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from omniretarget_jax.robot.kinematics import make_keypoint_model, point_kinematics
from omniretarget_jax.scene import generate, terrain_grid
from omniretarget_jax.solve import constraints
from omniretarget_jax.solve.frame import retract
from omniretarget_jax.solve.problem import Scene

FD_STEP = 1e-6
JAC_TOL = 1e-6  # metres per unit tangent step


def _float64(a):
    a = jnp.asarray(a)
    return a.astype(jnp.float64) if jnp.issubdtype(a.dtype, jnp.floating) else a


def _setup(retargeter, terrain):
    """(km, params, scene, q, probes_prev) in float64: a random pose (joints ~ N(0, 0.5) rad
    inside the limits) raised until its lowest sphere is 1 cm above z = 0, so that sphere,
    probe and pair rows all carry weight."""
    contact = retargeter.contact
    km = make_keypoint_model(
        retargeter.model,
        list(retargeter.mapping.body_names),
        retargeter.mapping.offsets,
        spheres=contact.spheres,
        probes=contact.probes,
        self_pairs=contact.self_pairs,
    )
    params = jax.tree.map(_float64, retargeter.params)
    grid = None
    if terrain:
        grid = jax.tree.map(_float64, terrain_grid(generate.stairs(rise=0.12, run=0.3, steps=3, start=-0.2), True, 0.02))
    scene = Scene(grid=grid, scale=jnp.asarray(1.0))
    rng = np.random.default_rng(3)
    q = np.zeros(retargeter.model.nq)
    q[3] = 1.0
    q[7:] = np.clip(rng.normal(0.0, 0.5, retargeter.model.nq - 7), np.asarray(km.lower) + 1e-3, np.asarray(km.upper) - 1e-3)
    k, s = km.num_keypoints, km.num_spheres
    points = np.asarray(_points(km, jnp.asarray(q)))
    q[2] += 0.01 - np.min(points[k : k + s, 2] - np.asarray(km.sphere_radii))
    probes = np.asarray(_points(km, jnp.asarray(q)))[k + s :]
    probes_prev = probes + rng.normal(0.0, 5e-4, probes.shape)
    probes_prev[:, 2] = 0.0  # on the ground at the frame before: every probe held
    return km, params, scene, jnp.asarray(q), jnp.asarray(probes_prev)


@jax.jit
def _points(km, q):
    """Every point of km (keypoints, sphere centres, probes) at q: (K + S + P, 3)."""
    return point_kinematics(km, q).points


@jax.jit
def _candidates(km, scene, q):
    """The constraint candidates chosen at q (constraints.candidates)."""
    kin = point_kinematics(km, q)
    return constraints.candidates(km, scene, kin.points, kin.points[km.num_keypoints : km.num_keypoints + km.num_spheres])


@jax.jit
def _evaluate(km, params, scene, q, probes_prev, chosen):
    """(g (M,), switches (M,), shared rows U) at q, for the chosen candidates, both feet in stance."""
    before = constraints.probes_before(scene, probes_prev)
    return constraints.evaluate(km, params, scene, point_kinematics(km, q), before, jnp.ones(2), chosen)


_retract = jax.jit(retract)
_jacobian_times = jax.jit(constraints.jacobian_times, static_argnums=0)


def _linearised(km, params, scene, q, probes_prev):
    """At q, with the candidates chosen there: (g (M,), switches (M,), U, G by jacobian_times
    column by column (M, nv), central differences (g(retract(q, +h e_i)) - g(retract(q, -h e_i)))
    / 2h (M, nv)), as numpy arrays. A few small programs, each evaluated once per column."""
    chosen = _candidates(km, scene, q)
    g, switches, rows = _evaluate(km, params, scene, q, probes_prev, chosen)
    steps = np.eye(q.shape[0] - 1) * FD_STEP

    def g_at(step):
        return np.asarray(_evaluate(km, params, scene, _retract(q, jnp.asarray(step)), probes_prev, chosen)[0])

    fd = np.stack([(g_at(step) - g_at(-step)) / (2 * FD_STEP) for step in steps], axis=1)
    layout = constraints.blocks(km, scene)
    dense = np.stack([np.asarray(_jacobian_times(layout, rows, jnp.asarray(e))) for e in np.eye(len(steps))], axis=1)
    return np.asarray(g), np.asarray(switches), np.asarray(rows), dense, fd


@pytest.mark.parametrize("terrain", [False, True], ids=["flat", "stairs"])
def test_constraint_jacobian_matches_central_differences(small_retargeter, terrain):
    """Every column of G = dg/dq (scene spheres, both sides of every probe band, sphere pairs)
    against (g(retract(q, +h e_i)) - g(retract(q, -h e_i))) / 2h with the candidates fixed."""
    with jax.enable_x64(True):
        km, params, scene, q, probes_prev = _setup(small_retargeter, terrain)
        g, switches, _, jacobian, fd = _linearised(km, params, scene, q, probes_prev)
    nv = q.shape[0] - 1
    assert jacobian.shape == (g.shape[0], nv) and np.all(switches == 1.0)
    np.testing.assert_allclose(jacobian, fd, rtol=0, atol=JAC_TOL)
    pairs = slice(g.shape[0] - constraints.num_pair_candidates(km), None)
    assert np.abs(fd[pairs, 6:]).max() > 0.1 and np.abs(fd[:, 3:6]).max() > 0.1  # not vacuous
    np.testing.assert_allclose(fd[pairs, :6], 0.0, atol=JAC_TOL)  # a pair's gap ignores the base


@pytest.mark.parametrize("terrain", [False, True], ids=["flat", "stairs"])
def test_shared_rows_give_the_dense_products(small_retargeter, terrain):
    """G^T v and G^T diag(d) G from the rows U with a probe's two sides sharing a row equal the
    products with the dense G (built column by column with jacobian_times)."""
    with jax.enable_x64(True):
        km, params, scene, q, probes_prev = _setup(small_retargeter, terrain)
        g, _, rows, dense, _ = _linearised(km, params, scene, q, probes_prev)
        rng = np.random.default_rng(5)
        v = rng.normal(size=g.shape[0])
        d = rng.integers(0, 2, g.shape[0]).astype(float)
        transposed = np.asarray(constraints.jacobian_transpose_times(constraints.blocks(km, scene), jnp.asarray(rows), jnp.asarray(v)))
        weights = np.asarray(constraints.row_weights(constraints.blocks(km, scene), jnp.asarray(d)))
    np.testing.assert_allclose(transposed, dense.T @ v, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose((rows.T * weights) @ rows, (dense.T * d) @ dense, rtol=1e-12, atol=1e-12)
    assert rows.shape[0] == g.shape[0] - 2 * km.probe_foot.shape[0]


def test_multipliers_follow_their_candidates(small_retargeter):
    """carried_multipliers: a tracked family's multiplier moves with its candidate to its new
    position, a candidate new to the family starts at 0, the untracked sticking family keeps its
    own; the blocks' sizes are the stacked constraint count."""
    with jax.enable_x64(True):
        km, params, scene, q, probes_prev = _setup(small_retargeter, False)
        layout = constraints.blocks(km, scene)
        old = _candidates(km, scene, q)
        assert sum(b.size for b in layout) == constraints.num_constraints(km, scene) == _evaluate(
            km, params, scene, q, probes_prev, old
        ).g.shape[0]
        new = tuple(c[::-1].at[0].set(-1) if b.tracked and b.size else c for c, b in zip(old, layout))
        mu = jnp.arange(1.0, constraints.num_constraints(km, scene) + 1.0)
        carried = np.asarray(constraints.carried_multipliers(layout, mu, old, new))
    offset = 0
    for block in layout:
        part, was = carried[offset : offset + block.size], np.asarray(mu[offset : offset + block.size])
        if block.tracked and block.size:
            np.testing.assert_array_equal(part, np.r_[0.0, was[::-1][1:]])
        else:
            np.testing.assert_array_equal(part, was)
        offset += block.size
    assert [b.size for b in layout if b.two_sided] == [4 * km.probe_foot.shape[0]]


def test_a_lifting_heel_is_let_go_and_the_toe_held(small_retargeter):
    """Sticking's switches, both feet in stance: the left foot flat on the ground (every probe
    2 mm up at the frame before: all held), the right one on its toe with its heel 3 cm up
    (its toe probes, the two farthest forward, held; its heel probes let go so that it can
    pitch); the right foot in swing: nothing held."""
    km, params, scene, _, _ = _setup(small_retargeter, terrain=False)
    local = np.concatenate([points for _, _, points in small_retargeter.contact.probes])
    foot = np.asarray(km.probe_foot)
    toe = np.asarray(km.probe_toe)
    for f in (0, 1):
        np.testing.assert_array_equal(np.flatnonzero(toe[foot == f]), np.sort(np.argsort(-local[foot == f, 0])[:2]))
    probes_prev = np.zeros((len(foot), 3))
    probes_prev[:, 2] = np.where((foot == 1) & (toe == 0), 0.03, 0.002)
    size = constraints.Sticking.count(km, scene)

    def held(stance):
        before = constraints.probes_before(scene, jnp.asarray(probes_prev))
        c = constraints.Context(km, params, scene, None, before, jnp.asarray(stance), None)
        return np.asarray(constraints.Sticking.switch(c, size)).reshape(2, -1, 2)[0, :, 0]  # per probe

    np.testing.assert_array_equal(held([1.0, 1.0]), np.where(foot == 0, 1.0, toe))
    np.testing.assert_array_equal(held([1.0, 0.0]), (foot == 0).astype(float))
