"""The quality report's per-clip figures on the device, for a solved batch (the converter's
sidecars), with the definitions of the host Evaluator (evaluate.py).

From the solved qpos (B, T, 7 + DOF) and the stacked ClipProblem (targets S, Laplacian square
roots C, source stance, valid frames, terrain scale), one jit(vmap) program gives per clip
(batch_figures) what QualityReport needs with per_frame=False; QualityLabels.report()
(labels.py) turns one clip's row into the QualityReport. Padded frames (valid False) count nowhere. The joints are clipped to
their limits and the base quaternion normalised first, as OmniRetargeter.result_from does.

Where the device differs from the host Evaluator (tolerances: tests/quality_tolerances.py):

- terrain penetration: the least of sdf(x) - r over a subset of the host's support points
  (geometry.collision_surface, spacing None): per body, the point farthest along each of
  SUPPORT_DIRECTIONS directions. A body's lowest point over the subset is within
  SUPPORT_ERROR (1.3 mm for G1, measured over 20,000 random directions) of the lowest over
  all its points, so on flat ground the depths are those of the host within that (and float32).
  On a terrain mesh the host takes surface samples every 1 cm, which also find a face or edge
  of a collision geom pressing on a terrain edge; the subset sees the geoms' extreme points
  only, so its depth can be lower there (climbing clips, solved and sunk 3 cm: within 1e-7).
- self-penetration: the solver's sphere model (robot.collision.robot_spheres) and its tested
  pairs (KeypointModel.self_pairs: bodies more than two joints apart, apart at the default
  pose; the host counts bodies more than one joint apart) instead of MuJoCo's contacts of the
  collision geoms; depth = max(0, -min gap) over the pairs. A sphere reaches up to its geom's bulge outside it, and a geom point may lie up
  to its coverage tolerance outside its spheres (collision.py), so the depth differs from the
  host's by up to about a centimetre where bodies touch (climbing clips: 4 to 5 mm).
- foot sliding: the source stance of the problem (prepare.stance_flags with the solver's
  stance_speed, which must equal the Evaluator's contact_step at 30 frames/s).
- everything is float32: speeds and accelerations of joints within 1e-3 relative.

Not covered: the object figures of a clip with a moving object (covers() is False: evaluate it
on the host) and the xyz_nudge resolver, whose qpos moves after the solve (device_quality
raises).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from ..cache import kept
from ..robot import collision
from ..robot.collision import unit_sphere_points
from ..robot.kinematics import body_poses
from ..scene.sdf import scaled_sdf_lookup
from ..settings import Resolver
from ..solve.constraints import sphere_gaps
from .contact import REFERENCE_RATE
from .joints import LIMIT_TOLERANCE
from .labels import QualityLabels

SUPPORT_DIRECTIONS = 1000
CHUNK = 128  # terrain points per chunk, all of one body
PAD_RADIUS = -1e3  # radius of a chunk's empty slots (distance z + 1 km)


def support_subset(points: np.ndarray, radii: np.ndarray, body_ids: np.ndarray, directions: int = SUPPORT_DIRECTIONS) -> np.ndarray:
    """Indices of the points (N, 3) with radii (N,) that are, per body of body_ids (N,), the
    farthest (p . u + r) along one of `directions` near-uniform unit directions u; kept on disk
    per input (cache.kept)."""

    def derive() -> dict[str, np.ndarray]:
        u = unit_sphere_points(directions)
        keep = []
        for body in np.unique(body_ids):
            mine = np.flatnonzero(body_ids == body)
            keep.append(mine[np.unique(np.argmax(points[mine] @ u.T + radii[mine, None], axis=0))])
        return {"indices": np.sort(np.concatenate(keep))}

    key = (np.asarray(points, np.float64), np.asarray(radii, np.float64), np.asarray(body_ids), directions)
    return kept("support_subset", key, derive, sources=[__file__, collision.__file__])["indices"]


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class QualityModel:
    """The robot on the device for the figures (arrays; N terrain points, S spheres, Q pairs,
    K mapped points, D joints).

    the terrain points in C chunks of CHUNK points of one body each: chunk_bodies (C,),
    chunk_columns (C,) the index of the chunk's body among the bodies with points (num_bodies
    of them), chunk_offsets (C, CHUNK, 3) body frame, chunk_radii (C, CHUNK) (PAD_RADIUS in
    the slots past a body's points: never the least); sphere_bodies (S,), sphere_offsets
    (S, 3), sphere_radii (S,); pair_matrix (S, S) bool, True at (i, j), i < j, of a tested
    sphere pair; toe_bodies (2,), toes (2, 3): the feet's toes (evaluate.toe_point);
    keypoint_bodies (K,), keypoint_offsets (K, 3); lower, upper, speed_limits,
    acceleration_limits (D,); scalars: framerate, penetration_tolerance, contact_distance,
    slide_speed (m/s), limit_tolerance.
    """

    tree: object
    chunk_bodies: jax.Array
    chunk_columns: jax.Array
    chunk_offsets: jax.Array
    chunk_radii: jax.Array
    sphere_bodies: jax.Array
    sphere_offsets: jax.Array
    sphere_radii: jax.Array
    pair_matrix: jax.Array
    toe_bodies: jax.Array
    toes: jax.Array
    keypoint_bodies: jax.Array
    keypoint_offsets: jax.Array
    lower: jax.Array
    upper: jax.Array
    speed_limits: jax.Array
    acceleration_limits: jax.Array
    framerate: jax.Array
    penetration_tolerance: jax.Array
    contact_distance: jax.Array
    slide_speed: jax.Array
    limit_tolerance: jax.Array
    num_bodies: int = field(metadata=dict(static=True), default=0)


def _masked_max(values: jax.Array, mask: jax.Array) -> jax.Array:
    """The largest of values where mask holds, 0 where it holds nowhere."""
    return jnp.where(jnp.any(mask), jnp.max(jnp.where(mask, values, -jnp.inf)), 0.0)


def clip_figures(model: QualityModel, grid, qpos: jax.Array, problem) -> dict:
    """Per-clip figures (scalars, and (K,) per-point tracking errors) of one clip: qpos
    (T, nq) as solved, problem its padded ClipProblem (no batch axis), grid the scene's
    terrain SdfGrid (None: flat ground). Names as FIGURES, indices for the labels (*_index)."""
    valid = problem.valid
    frames = jnp.sum(valid)
    last = frames - 1
    t = jnp.arange(valid.shape[0])
    dtype = model.chunk_offsets.dtype
    quat = qpos[:, 3:7] / jnp.linalg.norm(qpos[:, 3:7], axis=-1, keepdims=True)
    joints = jnp.clip(qpos[:, 7:], model.lower, model.upper)
    q = jnp.concatenate([qpos[:, :3], quat, joints], axis=1)

    xpos, xmat, _, _ = jax.vmap(body_poses, in_axes=(None, 0))(model.tree, q)  # (T, nbody, 3), (T, nbody, 3, 3)

    def place(bodies, offsets):
        return xpos[:, bodies] + jnp.einsum("tnij,nj->tni", xmat[:, bodies], offsets)

    def terrain(points):
        if grid is None:
            return points[..., 2]
        return scaled_sdf_lookup(grid, points, problem.terrain_scale)[0]

    out = {"frames": frames}

    # terrain penetration: least distance per body, then per frame
    bodies = model.chunk_bodies
    offsets = model.chunk_offsets[None]  # (1, C, CHUNK, 3)
    # written out per coordinate (elementwise, fused) rather than an einsum of contraction
    # length 3 (docs/HISTORY.md)
    along = lambda row: sum(row[..., j, None] * offsets[..., j] for j in range(3))  # noqa: E731
    if grid is None:  # heights only: z = x_z + R[2, :] . p
        heights = along(xmat[:, bodies, 2, :]) + xpos[:, bodies, 2, None]
    else:
        posed = jnp.stack([along(xmat[:, bodies, i, :]) + xpos[:, bodies, i, None] for i in range(3)], axis=-1)
        heights = terrain(posed)
    chunk_distance = jnp.min(heights - model.chunk_radii, axis=2)  # (T, C)
    per_body = jnp.full((valid.shape[0], model.num_bodies), jnp.inf, dtype).at[:, model.chunk_columns].min(chunk_distance)
    depth = jnp.maximum(0.0, -per_body.min(axis=1))
    deepest = jnp.argmax(jnp.where(valid, depth, -1.0))
    out["penetration_duration"] = jnp.sum(valid & (depth > model.penetration_tolerance)) / frames
    out["penetration_max_depth_m"] = depth[deepest]
    out["penetration_worst_body_index"] = jnp.argmin(per_body[deepest])

    # self-penetration of the tested sphere pairs, from the (T, S, S) gaps
    centres = place(model.sphere_bodies, model.sphere_offsets)  # (T, S, 3)
    gap = jnp.where(model.pair_matrix, sphere_gaps(model.sphere_radii, centres), jnp.inf).reshape(valid.shape[0], -1)
    self_distance = jnp.where(valid, jnp.minimum(0.0, gap.min(axis=1)), 0.0)
    self_depth = -self_distance
    worst_frame = jnp.argmin(self_distance)
    out["self_penetration_duration"] = jnp.sum(self_depth > model.penetration_tolerance) / frames
    out["self_penetration_max_depth_m"] = self_depth.max()
    out["self_penetration_worst_pair_index"] = jnp.where(self_distance[worst_frame] < 0, jnp.argmin(gap[worst_frame]), -1)

    # joint limits (after the clip to the limits: what the result holds)
    v = valid[:, None]
    violation = jnp.maximum(0.0, jnp.maximum(model.lower - joints, joints - model.upper))
    violation = jnp.where(v, violation, 0.0)
    beyond = violation > model.limit_tolerance
    out["joint_limit_violations"] = jnp.sum(beyond)
    out["joint_limit_worst_violation_rad"] = violation.max()
    out["joint_limit_worst_joint_index"] = jnp.where(beyond.any(), jnp.argmax(violation.reshape(-1)) % joints.shape[1], -1)
    margin = jnp.minimum(joints - model.lower, model.upper - joints)
    out["joint_limit_margin_min_rad"] = jnp.min(jnp.where(v, margin, jnp.inf))

    # joint rates: np.gradient's differences (one-sided at the clip's ends), second differences
    # with the ends repeating their neighbours (joints.py), on the clip's own frames
    f = model.framerate
    at = lambda i: joints[jnp.clip(i, 0, last)]  # noqa: E731
    central = (at(t + 1) - at(t - 1)) * f / 2.0
    one_sided = (at(t + 1) - at(t)) * f
    speed = jnp.abs(jnp.where((t == 0)[:, None], one_sided, jnp.where((t == last)[:, None], (at(t) - at(t - 1)) * f, central)))
    inner = jnp.clip(t, 1, last - 1)
    acceleration = jnp.abs((at(inner + 1) - 2.0 * at(inner) + at(inner - 1)) * f**2)
    for name, rate, limit in (("speed", speed, model.speed_limits), ("acceleration", acceleration, model.acceleration_limits)):
        per_joint = jnp.max(jnp.where(v, rate, -jnp.inf), axis=0)
        out[f"joint_{name}_peak"] = per_joint.max()
        out[f"joint_{name}_peak_index"] = jnp.argmax(per_joint)
        out[f"joint_{name}_peak_ratio"] = jnp.max(jnp.where(jnp.isfinite(limit), per_joint / limit, 0.0))
        out[f"joint_{name}_violations"] = jnp.sum(v & (rate > limit))

    # foot sliding of the robot toes on the source's stance frames
    toes = place(model.toe_bodies, model.toes)  # (T, 2, 3)
    step = jnp.linalg.norm(toes[1:, :, :2] - toes[:-1, :, :2], axis=-1) * f
    robot_speed = jnp.concatenate([jnp.zeros((1, 2), dtype), step], axis=0)
    stance = (problem.stance > 0.5) & v & (t > 0)[:, None]
    sliding = stance & (robot_speed > model.slide_speed)
    contacts = jnp.sum(stance)
    out["foot_sliding_duration"] = jnp.where(contacts > 0, jnp.sum(sliding) / jnp.maximum(contacts, 1), 0.0)
    out["foot_sliding_max_speed_m_s"] = _masked_max(robot_speed, stance)
    out["stance_frames_left"], out["stance_frames_right"] = jnp.sum(stance, axis=0)

    # mapped points against the targets: contact preservation, tracking, interaction energy
    points = place(model.keypoint_bodies, model.keypoint_offsets)  # (T, K, 3)
    targets = problem.targets
    source_contact = v & (terrain(targets) <= model.contact_distance)
    kept = source_contact & (terrain(points) <= model.contact_distance)
    out["contact_frames"] = jnp.sum(source_contact)
    out["contact_preserved"] = jnp.sum(kept)
    error = jnp.linalg.norm(points - targets, axis=-1)  # (T, K)
    count = frames * error.shape[1]
    out["tracking_error_mean_m"] = jnp.sum(jnp.where(v, error, 0.0)) / count
    out["tracking_error_max_m"] = jnp.max(jnp.where(v, error, 0.0))
    out["tracking_error_per_point_m"] = jnp.sum(jnp.where(v, error, 0.0), axis=0) / frames
    residual = jnp.einsum("tkl,tld->tkd", problem.frame_laplacian_sqrt(), points - targets)
    energy = jnp.sum(jnp.square(residual), axis=(1, 2))
    out["laplacian_energy_mean"] = jnp.sum(jnp.where(valid, energy, 0.0)) / frames
    out["laplacian_energy_max"] = jnp.max(jnp.where(valid, energy, 0.0))
    return out


@jax.jit
def batch_figures(model: QualityModel, grid, qpos: jax.Array, problems) -> dict:
    """clip_figures over a leading batch axis of qpos (B, T, nq) and problems: each (B, ...)."""
    return jax.vmap(lambda qp, p: clip_figures(model, grid, qp, p))(qpos, problems)


@dataclass(frozen=True)
class DeviceQuality:
    """The device side of the figures: the QualityModel, the scene's terrain grid (None: flat
    ground), and the labels that turn a clip's row into its report."""

    model: QualityModel
    grid: object
    labels: QualityLabels

    def figures(self, qpos, problems) -> dict:
        """batch_figures of a batch on the device (asynchronous)."""
        return batch_figures(self.model, self.grid, qpos, problems)


def device_quality(retargeter, evaluator) -> DeviceQuality:
    """The DeviceQuality of a retargeter and its Evaluator (evaluate.Evaluator: its feet,
    toes, limits, thresholds and settings). ValueError when the solver's stance speed is not
    the Evaluator's contact step at 30 frames/s (the device reads the problem's stance), and for
    the xyz_nudge resolver."""
    if retargeter.settings.solve.penetration_resolver is Resolver.XYZ_NUDGE:
        raise ValueError("device quality figures are of the solved qpos, which xyz_nudge moves afterwards")
    settings = evaluator.settings
    contact_speed = settings.contact_step * REFERENCE_RATE
    stance_speed = retargeter.settings.preparation.stance_speed
    if not np.isclose(stance_speed, contact_speed, rtol=0, atol=1e-9):
        raise ValueError(
            f"device quality figures need the solver's stance_speed ({stance_speed}) to equal "
            f"the evaluation's contact_step * 30 ({contact_speed}): the source stance is the problem's"
        )
    model = retargeter.model
    surface = evaluator.support
    keep = support_subset(surface.points, surface.radii, surface.body_ids)
    chunk_bodies, chunk_columns, chunk_offsets, chunk_radii = [], [], [], []
    for column, body in enumerate(surface.bodies):
        mine = keep[surface.body_ids[keep] == body]
        for start in range(0, len(mine), CHUNK):
            part = mine[start : start + CHUNK]
            offsets, radii = np.zeros((CHUNK, 3)), np.full(CHUNK, PAD_RADIUS)
            offsets[: len(part)], radii[: len(part)] = surface.points[part], surface.radii[part]
            chunk_bodies.append(body)
            chunk_columns.append(column)
            chunk_offsets.append(offsets)
            chunk_radii.append(radii)
    spheres = retargeter.contact.spheres
    pairs = np.asarray(retargeter.contact.self_pairs, np.int64).reshape(-1, 2)
    pair_matrix = np.zeros((spheres.count, spheres.count), bool)
    pair_matrix[pairs[:, 0], pairs[:, 1]] = True
    sphere_bodies = np.asarray(spheres.body_ids)
    name = lambda b: model.body(int(b)).name  # noqa: E731
    # cast on the host and put: jnp.asarray would compile a conversion per shape
    f32 = lambda a: jax.device_put(np.asarray(a, np.float32))  # noqa: E731
    i32 = lambda a: jax.device_put(np.asarray(a, np.int32))  # noqa: E731
    quality = QualityModel(
        tree=retargeter.keypoints.tree,
        chunk_bodies=i32(chunk_bodies),
        chunk_columns=i32(chunk_columns),
        chunk_offsets=f32(np.stack(chunk_offsets)),
        chunk_radii=f32(np.stack(chunk_radii)),
        sphere_bodies=i32(sphere_bodies),
        sphere_offsets=f32(spheres.centers),
        sphere_radii=f32(spheres.radii),
        pair_matrix=jax.device_put(pair_matrix),
        toe_bodies=i32(evaluator.foot_ids),
        toes=f32(np.stack(evaluator.toes)),
        keypoint_bodies=i32(evaluator.keypoint_ids),
        keypoint_offsets=f32(evaluator.mapping.offsets),
        lower=f32(evaluator.joints.lower),
        upper=f32(evaluator.joints.upper),
        speed_limits=f32(evaluator.velocity_limits),
        acceleration_limits=f32(evaluator.acceleration_limits),
        framerate=f32(retargeter.settings.preparation.framerate),
        penetration_tolerance=f32(settings.penetration_tolerance),
        contact_distance=f32(settings.contact_distance),
        slide_speed=f32(settings.slide_step * REFERENCE_RATE),
        limit_tolerance=f32(LIMIT_TOLERANCE),
        num_bodies=len(surface.bodies),
    )
    report_settings = {
        **asdict(settings),
        "evaluated_on": "device (metrics/device.py)",
        "surface": f"support points along {SUPPORT_DIRECTIONS} directions per body",
        "surface_points": int(len(keep)),
        "self_collision": "sphere model",
        "feet": list(evaluator.feet),
        "source_feet": list(evaluator.source_feet),
        "self_collision_pairs": int(len(pairs)),
        "terrain": "flat" if retargeter.scene.grid is None else "mesh",
        "source": True,
        "thresholds": asdict(evaluator.thresholds),
    }
    labels = QualityLabels(
        body_names=tuple(name(b) for b in surface.bodies),
        sphere_body_names=tuple(name(b) for b in sphere_bodies),
        joint_names=tuple(evaluator.joints.names),
        target_names=tuple(evaluator.mapping.target_names),
        speed_limited=bool(np.isfinite(evaluator.velocity_limits).any()),
        acceleration_limited=bool(np.isfinite(evaluator.acceleration_limits).any()),
        thresholds=evaluator.thresholds,
        settings=report_settings,
    )
    return DeviceQuality(quality, retargeter.scene.grid, labels)
