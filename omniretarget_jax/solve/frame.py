"""The per-frame solve: damped Gauss-Newton on the tangent space, joint limits held exactly,
contact and collision constraints through an augmented Lagrangian (solve/constraints.py).

Objective of configuration q at one frame (mesh.py gives C, S):

    E(q) = |C (P(q) - S)|^2 + w_s |q - q_prev|^2 + w_o |log(R(q) R_t^T)|^2 + sum_j w_j (theta_j - c_j)^2

(c: the default pose's joint angles, SolverParams.joint_prior_center), each term a residual of
solve/costs.py that gives its value and its Gauss-Newton rows,

and the merit function E(q) + psi(g(q), mu). Each iteration linearises the tracked points,
P(q + dq) ~ P(q) + J dq, and the constraints, g(q + dq) ~ g + G dq, solves (A + lambda I) dq = -b
over the free coordinates (a joint at a limit whose gradient pushes outward is held), scales dq
to |dq| <= max_step, retracts, clips the joints into their limits and keeps the step only if the
merit fell by a relative 1e-5 (more than float32 round-off); lambda grows tenfold after a
rejected step and shrinks tenfold after a kept one, never below `damping`.

psi is piecewise quadratic: constraint i enters A and b only where mu_i - rho g_i(q + dq) > 0.
The step is solved with the constraints active at q or made active by a predicted step dq_p,
mu - rho g > 0 or mu - rho (g + G dq_p) > 0: a constraint that is satisfied but would be crossed (a
stance foot's 1 mm band, a sphere just above the ground) is then in the model, and the step
stops at it instead of overshooting and being rejected; one active at q stays in the model for
the step. The predicted step is the last one taken or tried: on a frame's first iteration the
motion of the frame before, difference(q, q_prev) at its end (FrameState.motion, zero before
the first frame), the first and largest step of a frame following the targets about as far as
they moved; later, the previous iteration's dq; it costs no factorisation beyond the step's
own. The multipliers take their update mu <- max(0, mu - rho g) every `multiplier_interval`
iterations and after the last one (by default after the third and the last), warm-started
from the previous frame. (docs/HISTORY.md, the per-frame solve, gives the figures behind
these choices.)
With every constraint switched off the merit is E, which never increases. The candidate
spheres and pairs are fixed for the frame: picked after the last iteration of the frame
before at its solution (constraints.candidates), the multipliers carried over to them.
The normal equations are solved by Cholesky factorisation: the damped matrix is symmetric positive
definite (lambda >= damping > 0), and XLA's LU solve runs a pivot loop of nv tiny steps.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import jax.scipy.linalg

from ..robot.kinematics import KeypointModel, PointKinematics, point_jacobian, point_kinematics
from . import constraints, costs
from .costs import difference, retract
from .layout import split_points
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
    """What one frame hands the next: q (nq,), the PointKinematics at q (its points: keypoints,
    sphere centres, sole probes), the constraint multipliers (M,), each constraint
    family's candidates for the next frame (constraints.candidates) and its motion
    difference(q, q_prev) (nv,), the next frame's first predicted step. The next frame starts at q with these kinematics: the program
    evaluates the forward kinematics only inside the iterations (and once for the first frame)."""

    q: jax.Array
    kinematics: PointKinematics
    multipliers: jax.Array
    candidates: tuple
    motion: jax.Array


class Iterate(NamedTuple):
    """The state of a frame's Gauss-Newton loop: q (nq,), its PointKinematics kin and keypoint
    Jacobian jac (K, 3, nv), objective E(q), merit E(q) + psi, cons the constraints at q
    (constraints.Evaluated), the multipliers (M,), the damping lam, accepted (steps kept) and
    predicted (nv,), the step that predicts the next active set."""

    q: jax.Array
    kin: PointKinematics
    jac: jax.Array
    objective: jax.Array
    merit: jax.Array
    cons: "constraints.Evaluated"
    multipliers: jax.Array
    lam: jax.Array
    accepted: jax.Array
    predicted: jax.Array


LIFT_STEPS = 3

# A frame whose constraints are still violated by more than EXTRA_VIOLATION (m) beyond their
# tolerances after its iterations goes on for up to EXTRA_ITERATIONS more, while it stays so
# (docs/HISTORY.md).
EXTRA_ITERATIONS = 6
EXTRA_VIOLATION = 0.002


def lifted_start(km: KeypointModel, scene: Scene, q: jax.Array) -> tuple[jax.Array, PointKinematics]:
    """q (nq,) with the base raised until no collision sphere is below the scene, and its
    PointKinematics: z += the deepest sphere's depth, LIFT_STEPS fixed-point steps
    (one is exact on flat ground and flat tops). A first-frame guess inside a terrain (the
    source standing on a box, the robot's straight legs reaching into it) would otherwise start
    the solve where the distance's gradient points sideways out of the box, and the first frame
    could settle inside it.

    One loop of LIFT_STEPS + 1 kinematics evaluations (the last at the lifted q, without a
    lift): the forward kinematics is the largest part of the compiled program, so it appears in
    it once here, not once per step."""
    if km.num_spheres == 0:
        return q, point_kinematics(km, q)

    def lift(i, carry):
        q, _ = carry
        kin = point_kinematics(km, q)
        distance, _ = constraints.scene_distance(scene, split_points(km, kin.points).spheres)
        depth = jnp.maximum(0.0, -jnp.min(distance - km.sphere_radii))
        return q.at[2].add(jnp.where(i < LIFT_STEPS, depth, 0.0)), kin

    # zeros that depend on q: under vmap the loop's carry is batched from the start, so the
    # loop body (the kinematics) is batched once, not a second time for a carry that became batched
    like_q = jnp.zeros((), q.dtype) * q[0]
    zeros = jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype) + like_q.astype(x.dtype), jax.eval_shape(point_kinematics, km, q))
    return jax.lax.fori_loop(0, LIFT_STEPS + 1, lift, (q, zeros))


def initial_state(km: KeypointModel, scene: Scene, q: jax.Array, object_pose: ObjectPose | None = None) -> FrameState:
    """The state before the first frame: q lifted out of the scene (lifted_start), its sole
    probes, zero multipliers, the candidates at q (object_pose: the moving object's pose at the
    first frame, with scene.object_grid)."""
    q, kin = lifted_start(km, scene, q)
    centres = split_points(km, kin.points).spheres
    multipliers = jnp.zeros(constraints.num_constraints(km, scene), q.dtype)
    motion = jnp.zeros(q.shape[0] - 1, q.dtype)
    return FrameState(q, kin, multipliers, constraints.candidates(km, scene, kin.points, centres, object_pose), motion)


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
    kept), violation (largest constraint violation beyond its tolerance, metres). A frame runs
    its `iterations`, then up to EXTRA_ITERATIONS more while a constraint stays violated by
    more than EXTRA_VIOLATION.
    """
    q_prev = state.q
    previous = split_points(km, state.kinematics.points)
    probes_prev = constraints.probes_before(scene, previous.probes)
    rho = params.constraint_penalty
    chosen = state.candidates
    layout = constraints.blocks(km, scene)

    def terms(q, kin, jac):
        """The residual terms of the objective at q (kinematics kin, keypoint Jacobian jac)."""
        context = costs.CostContext(q, q_prev, split_points(km, kin.points).keypoints, jac, frame, params, smoothness)
        return [cost(context) for cost in costs.COSTS]

    def measure(q, kin, jac, multipliers):
        """Objective, merit and the constraints (g, switches, rows of G) at q (kinematics kin)
        with the frame's candidates."""
        objective = costs.energy(terms(q, kin, jac))
        cons = constraints.evaluate(km, params, scene, kin, probes_prev, frame.stance, chosen, frame.object_pose)
        return objective, objective + constraints.penalty(cons.g, cons.switches, multipliers, rho), cons

    nv = q_prev.shape[0] - 1
    lam0 = jnp.asarray(params.damping, q_prev.dtype)

    def gradient(q, b, cons, pull, active):
        """b_c (nv,) of the model with the constraints (M,) active, zero on the held joints (a
        joint at a limit whose gradient pushes outward), and the free coordinates (nv,) 0/1."""
        _, _, rows = cons
        b_c = b - 0.5 * constraints.jacobian_transpose_times(layout, rows, active * pull)
        theta = q[7:]
        held = ((theta <= km.lower) & (b_c[6:] > 0)) | ((theta >= km.upper) & (b_c[6:] < 0))
        free = jnp.concatenate([jnp.ones(6, bool), ~held]).astype(b.dtype)
        return b_c * free, free

    def factored(a, cons, active, free, lam):
        """Lower Cholesky factor (nv, nv) of A_c = A + rho/2 G^T diag(active) G + lam I on the
        free coordinates (identity rows and columns on the held ones); A = (L, d) of
        costs.normal_equations. L and the active rows of G enter one product W^T W, W = [L;
        sqrt(rho/2 active) G]."""
        (jl, diag), (_, _, rows) = a, cons
        weights = jnp.sqrt(0.5 * rho * constraints.row_weights(layout, active))
        stacked = jnp.concatenate([jl.T, rows.T * weights], axis=1)  # W^T (nv, 3K + R)
        a_c = stacked @ stacked.T + jnp.diag(diag)
        a_free = a_c * free[:, None] * free[None, :] + jnp.diag(1.0 - free) + lam * jnp.eye(nv)
        return jax.scipy.linalg.cho_factor(a_free, lower=True)[0]

    def bounded(factor, b_c):
        """The step dq = -A_c^-1 b_c scaled to |dq| <= max_step."""
        dq = -jax.scipy.linalg.cho_solve((factor, True), b_c)
        return dq * jnp.minimum(1.0, params.max_step / jnp.maximum(jnp.linalg.norm(dq), 1e-12))

    def keypoint_jacobian(kin):
        """J (K, 3, nv) of the keypoints at kin."""
        return point_jacobian(km, kin, split_points(km, kin.points).keypoints, split_points(km, km.ancestors).keypoints)

    def step(i, it: Iterate) -> Iterate:
        g, switches, rows = it.cons
        jl, diag, b = costs.normal_equations(terms(it.q, it.kin, it.jac), nv)
        a = (jl, diag)
        pull = it.multipliers - rho * g  # psi's force on each constraint, where it is active
        active = switches * (pull > 0)
        if g.shape[0]:  # the active set of the predicted step (see the docstring)
            crossing = pull - rho * constraints.jacobian_times(layout, rows, it.predicted) > 0
            active = switches * (crossing | (pull > 0))
        b_c, free = gradient(it.q, b, it.cons, pull, active)
        dq = bounded(factored(a, it.cons, active, free, it.lam), b_c)
        q_new = retract(it.q, dq)
        q_new = q_new.at[7:].set(jnp.clip(q_new[7:], km.lower, km.upper))
        kin_new = point_kinematics(km, q_new)
        jac_new = keypoint_jacobian(kin_new)
        objective_new, merit_new, cons_new = measure(q_new, kin_new, jac_new, it.multipliers)
        better = merit_new < it.merit - 1e-5 * jnp.abs(it.merit)
        pick = lambda new, old: jax.tree.map(lambda n, o: jnp.where(better, n, o), new, old)  # noqa: E731
        q, kin, jac, objective, cons = pick(
            (q_new, kin_new, jac_new, objective_new, cons_new), (it.q, it.kin, it.jac, it.objective, it.cons)
        )
        g, switches, _ = cons
        update = (i < iterations) & (i % params.multiplier_interval == 0)
        updated = constraints.updated_multipliers(g, switches, it.multipliers, rho)
        multipliers = jnp.where(update, updated, it.multipliers)
        return Iterate(
            q=q,
            kin=kin,
            jac=jac,
            objective=objective,
            merit=objective + constraints.penalty(g, switches, multipliers, rho),
            cons=cons,
            multipliers=multipliers,
            lam=jnp.where(better, jnp.maximum(it.lam * 0.1, params.damping), it.lam * 10.0),
            accepted=it.accepted + better.astype(jnp.int32),
            predicted=dq,
        )

    kin = state.kinematics
    jac = keypoint_jacobian(kin)
    e_initial, merit, cons = measure(q_prev, kin, jac, state.multipliers)
    # the counters and damping as functions of the lane's own values (zero times them): under
    # vmap the loop's whole carry is batched from the start, so its body is batched once
    lane_zero = jnp.zeros((), jnp.int32) * iterations
    start = Iterate(q_prev, kin, jac, e_initial, merit, cons, state.multipliers, lam0 + 0 * e_initial, lane_zero, state.motion)

    def more(loop):
        """Whether iteration i runs: the frame's iterations, then up to EXTRA_ITERATIONS more
        while a constraint is violated by more than EXTRA_VIOLATION."""
        i, it = loop
        violated = constraints.violation(it.cons.g, it.cons.switches) > EXTRA_VIOLATION
        return (i <= iterations) | ((iterations > 0) & (i <= iterations + EXTRA_ITERATIONS) & violated)

    _, it = jax.lax.while_loop(more, lambda loop: (loop[0] + 1, step(*loop)), (lane_zero + 1, start))
    q, kin, objective, multipliers = it.q, it.kin, it.objective, it.multipliers
    g, switches, _ = it.cons
    multipliers = constraints.updated_multipliers(g, switches, multipliers, rho)
    candidates = constraints.candidates(km, scene, kin.points, previous.spheres, frame.object_pose)
    multipliers = constraints.carried_multipliers(layout, multipliers, chosen, candidates)
    diagnostics = {
        "energy_initial": e_initial,
        "energy": objective,
        "accepted": it.accepted,
        "violation": constraints.violation(g, switches),
    }
    return FrameState(q, kin, multipliers, candidates, difference(q, q_prev)), diagnostics
