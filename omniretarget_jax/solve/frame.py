"""The per-frame solve: damped Gauss-Newton on the tangent space, joint limits held exactly,
contact and collision constraints through an augmented Lagrangian (solve/constraints.py).

Objective of configuration q at one frame (mesh.py gives C, S):

    E(q) = |C (P(q) - S)|^2 + w_s |q - q_prev|^2 + w_o |log(R(q) R_t^T)|^2 + sum_j w_j theta_j^2

and the merit function E(q) + psi(g(q), mu). Each iteration linearises the tracked points,
P(q + dq) ~ P(q) + J dq, and the constraints, g(q + dq) ~ g + G dq, solves (A + lambda I) dq = -b
over the free coordinates (a joint at a limit whose gradient pushes outward is held), scales dq
to |dq| <= max_step, retracts, clips the joints into their limits and keeps the step only if the
merit fell by a relative 1e-5 (more than float32 round-off); lambda grows tenfold after a
rejected step and shrinks tenfold after a kept one, never below `damping`.

psi is piecewise quadratic: constraint i enters A and b only where mu_i - rho g_i(q + dq) > 0.
The system is solved twice, first with the constraints active at q, then with those the first
step makes active: a constraint that is satisfied but would be crossed (a stance foot's 1 mm
band, a sphere just above the ground) is then in the model, and the step stops at it instead of
overshooting and being rejected. The multipliers take their update mu <- max(0, mu - rho g)
every `multiplier_interval` iterations and after the last one (by default once per frame, the
method of multipliers with one inner solve per frame, warm-started from the previous frame).
With every constraint switched off the merit is E, which never increases. After the last
iteration the constrained spheres and sphere pairs of the next frame are picked at the
solution (constraints.candidates) and the multipliers carried over to them. The normal
equations are solved by Cholesky factorisation: the damped matrix is symmetric positive
definite (lambda >= damping > 0), and XLA's LU solve runs a pivot loop of nv tiny steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import jax.scipy.linalg

from ..robot.kinematics import KeypointModel, PointKinematics, point_jacobian, point_kinematics
from ..rotations import quat_conjugate, quat_exp, quat_log, quat_multiply, quat_normalize
from . import constraints
from .problem import ObjectPose, Scene, SolverParams


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class FrameData:
    """One frame of a ClipProblem: targets (K, 3), laplacian_sqrt (K, K),
    base_quat_target (4,), stance (2,) feet in stance (left, right), object_pose: the moving
    object's ObjectPose at this frame, or None."""

    targets: jax.Array
    laplacian_sqrt: jax.Array
    base_quat_target: jax.Array
    stance: jax.Array
    object_pose: ObjectPose | None = None


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class FrameState:
    """What one frame hands the next: q (nq,), the sole probes' xy (P, 2) and the sphere
    centres (S, 3) at q, the constraint multipliers (M,) and the candidate spheres and pairs for
    the next frame."""

    q: jax.Array
    probes: jax.Array
    centres: jax.Array
    multipliers: jax.Array
    candidates: constraints.Candidates


def retract(q: jax.Array, dq: jax.Array) -> jax.Array:
    """q (nq,) moved by the tangent vector dq (nv,): base rotation updated in the world frame."""
    quat = quat_normalize(quat_multiply(quat_exp(dq[3:6]), q[3:7]))
    return jnp.concatenate([q[:3] + dq[:3], quat, q[7:] + dq[6:]])


def difference(q: jax.Array, q_ref: jax.Array) -> jax.Array:
    """Tangent vector (nv,) from q_ref to q: retract(q_ref, difference(q, q_ref)) = q."""
    rotation = quat_log(quat_multiply(q[3:7], quat_conjugate(q_ref[3:7])))
    return jnp.concatenate([q[:3] - q_ref[:3], rotation, q[7:] - q_ref[7:]])


def frame_energy(points, q, q_prev, targets, laplacian_sqrt, base_quat_target, params, smoothness):
    """E(q) for mapped points (K, 3) at q; smoothness is w_s (0 on the first frame)."""
    laplacian = jnp.sum(jnp.square(laplacian_sqrt @ (points - targets)))
    smooth = jnp.sum(jnp.square(difference(q, q_prev)))
    orientation = jnp.sum(jnp.square(quat_log(quat_multiply(q[3:7], quat_conjugate(base_quat_target)))))
    prior = jnp.sum(params.joint_prior * jnp.square(q[7:]))
    return laplacian + smoothness * smooth + params.orientation * orientation + prior


LIFT_STEPS = 3


def lifted_start(km: KeypointModel, scene: Scene, q: jax.Array) -> tuple[jax.Array, jax.Array]:
    """q (nq,) with the base raised until no collision sphere is below the scene, and all
    tracked points (N, 3) there: z += the deepest sphere's depth, LIFT_STEPS fixed-point steps
    (one is exact on flat ground and flat tops). A first-frame guess inside a terrain (the
    source standing on a box, the robot's straight legs reaching into it) would otherwise start
    the solve where the distance's gradient points sideways out of the box, and the first frame
    could settle inside it.

    One loop of LIFT_STEPS + 1 kinematics evaluations (the last at the lifted q, without a
    lift): the forward kinematics is the largest part of the compiled program, so it appears in
    it once here, not once per step."""
    if km.num_spheres == 0:
        return q, point_kinematics(km, q).points
    k = km.num_keypoints

    def lift(i, carry):
        q, _ = carry
        points = point_kinematics(km, q).points
        distance, _ = constraints.scene_distance(scene, points[k : k + km.num_spheres])
        depth = jnp.maximum(0.0, -jnp.min(distance - km.sphere_radii))
        return q.at[2].add(jnp.where(i < LIFT_STEPS, depth, 0.0)), points

    points = jnp.zeros(km.offsets.shape, q.dtype)
    return jax.lax.fori_loop(0, LIFT_STEPS + 1, lift, (q, points))


def initial_state(km: KeypointModel, scene: Scene, q: jax.Array, object_pose: ObjectPose | None = None) -> FrameState:
    """The state before the first frame: q lifted out of the scene (lifted_start), its sole
    probes, zero multipliers, the candidates at q (object_pose: the moving object's pose at the
    first frame, with scene.object_grid)."""
    q, points = lifted_start(km, scene, q)
    k, s = km.num_keypoints, km.num_spheres
    probes, centres = points[k + s :, :2], points[k : k + s]
    multipliers = jnp.zeros(constraints.num_constraints(km, scene), q.dtype)
    return FrameState(q, probes, centres, multipliers, constraints.candidates(km, scene, points, centres, object_pose))


def solve_frame(
    km: KeypointModel,
    params: SolverParams,
    scene: Scene,
    frame: FrameData,
    state: FrameState,
    smoothness: jax.Array,
    iterations: jax.Array,
) -> tuple[FrameState, dict]:
    """Solve one frame starting from the previous frame's state; returns the new state and
    diagnostics: energy_initial and energy (objective E at the start and end), accepted (steps
    kept), violation (largest constraint violation beyond its tolerance, metres).
    """
    q_prev = state.q
    k = km.num_keypoints
    rho = params.constraint_penalty

    def measure(q, kin, multipliers):
        objective = frame_energy(
            kin.points[:k], q, q_prev, frame.targets, frame.laplacian_sqrt, frame.base_quat_target, params, smoothness
        )
        g, switches, jac_g = constraints.evaluate(
            km, params, scene, kin, state.probes, frame.stance, state.candidates, frame.object_pose
        )
        merit = objective + constraints.penalty(g, switches, multipliers, rho)
        return objective, merit, (g, switches, jac_g)

    nv = q_prev.shape[0] - 1

    def step(i, carry):
        q, points, jac, objective, merit, cons, multipliers, lam, accepted, e_initial = carry
        g, switches, jac_g = cons
        jl = jnp.einsum("kl,ldv->kdv", frame.laplacian_sqrt, jac).reshape(-1, nv)
        rl = (frame.laplacian_sqrt @ (points[:k] - frame.targets)).reshape(-1)
        diff = difference(q, q_prev)
        orient = quat_log(quat_multiply(q[3:7], quat_conjugate(frame.base_quat_target)))
        diag = smoothness * jnp.ones(nv)
        diag = diag.at[3:6].add(params.orientation).at[6:].add(params.joint_prior)
        a = jl.T @ jl + jnp.diag(diag)
        b = jl.T @ rl + smoothness * diff
        b = b.at[3:6].add(params.orientation * orient).at[6:].add(params.joint_prior * q[7:])
        pull = multipliers - rho * g  # psi's force on each constraint, where it is active

        def bounded_step(active):
            """The damped step of the model with these constraints (M,) active, |dq| bounded."""
            a_c = a + 0.5 * rho * (jac_g.T * active) @ jac_g
            b_c = b - 0.5 * jac_g.T @ (active * pull)
            theta = q[7:]
            held = ((theta <= km.lower) & (b_c[6:] > 0)) | ((theta >= km.upper) & (b_c[6:] < 0))
            free = jnp.concatenate([jnp.ones(6, bool), ~held]).astype(a.dtype)
            a_free = a_c * free[:, None] * free[None, :] + jnp.diag(1.0 - free) + lam * jnp.eye(nv)
            dq = -jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(a_free), b_c * free)
            norm = jnp.linalg.norm(dq)
            return dq * jnp.minimum(1.0, params.max_step / jnp.maximum(norm, 1e-12)) * (i > 0)

        dq = bounded_step(switches * (pull > 0))
        if g.shape[0]:  # active set of the linearised step, then its step (see the docstring)
            dq = bounded_step(switches * (pull - rho * (jac_g @ dq) > 0))
        q_new = retract(q, dq)
        q_new = q_new.at[7:].set(jnp.clip(q_new[7:], km.lower, km.upper))
        kin = point_kinematics(km, q_new)
        points_new = kin.points
        jac_new = point_jacobian(km, kin, points_new[:k], km.ancestors[:k])
        objective_new, merit_new, cons_new = measure(q_new, kin, multipliers)
        better = (merit_new < merit - 1e-5 * jnp.abs(merit)) | (i == 0)
        pick = lambda new, old: jax.tree.map(lambda n, o: jnp.where(better, n, o), new, old)  # noqa: E731
        q, points, jac, objective, cons = pick(
            (q_new, points_new, jac_new, objective_new, cons_new), (q, points, jac, objective, cons)
        )
        g, switches, _ = cons
        update = (i > 0) & (i < iterations) & (i % params.multiplier_interval == 0)
        updated = constraints.updated_multipliers(g, switches, multipliers, rho)
        multipliers = jnp.where(update, updated, multipliers)
        merit = objective + constraints.penalty(g, switches, multipliers, rho)
        return (
            q,
            points,
            jac,
            objective,
            merit,
            cons,
            multipliers,
            jnp.where(better, jnp.maximum(lam * 0.1, params.damping), lam * 10.0),
            accepted + (better & (i > 0)).astype(jnp.int32),
            jnp.where(i == 0, objective_new, e_initial),
        )

    # Iteration 0 only evaluates the start (dq = 0), so point_kinematics() appears once.
    dtype = q_prev.dtype
    num_points, dof = km.ancestors.shape
    zeros_points = jnp.zeros((num_points, 3), dtype)
    zeros_jac = jnp.zeros((k, 3, nv), dtype)
    zeros_kin = PointKinematics(zeros_points, jnp.zeros(3, dtype), jnp.zeros((dof, 3), dtype), jnp.zeros((dof, 3), dtype))
    _, _, cons0 = measure(q_prev, zeros_kin, state.multipliers)
    inf = jnp.asarray(jnp.inf, dtype)
    carry = (
        q_prev, zeros_points, zeros_jac, inf, inf, cons0, state.multipliers,
        jnp.asarray(params.damping, dtype), jnp.int32(0), jnp.asarray(0.0, dtype),
    )
    q, points, _, objective, _, cons, multipliers, _, accepted, e_initial = jax.lax.fori_loop(
        0, iterations + 1, step, carry
    )
    g, switches, _ = cons
    multipliers = constraints.updated_multipliers(g, switches, multipliers, rho)
    probes, centres = points[k + km.num_spheres :, :2], points[k : k + km.num_spheres]
    candidates = constraints.candidates(km, scene, points, state.centres, frame.object_pose)
    multipliers = constraints.carried_multipliers(km, multipliers, state.candidates, candidates)
    diagnostics = {
        "energy_initial": e_initial,
        "energy": objective,
        "accepted": accepted,
        "violation": constraints.violation(g, switches),
    }
    return FrameState(q, probes, centres, multipliers, candidates), diagnostics
