"""Robot model loading: URDF or MJCF -> ``mujoco.MjModel`` with a free-floating base.

Every robot goes through ``mujoco.MjSpec``. The loaded model always has a free joint on its
root body as joint 0, so ``qpos = [base xyz, base quat wxyz, joints...]`` (nq = 7 + DOF) and
``qvel = [base linear, base angular, joints...]`` (nv = 6 + DOF). All other joints are hinge or
slide joints.

URDF import settings (set on the parsed file, before MuJoCo reads it):
- ``fusestatic="false"``: links on fixed joints stay bodies (the root link, ``head_link``, ...);
- ``discardvisual="false"``: visual geoms are kept (height detection and rendering use them);
- mesh file names (``meshes/x.STL``, ``package://pkg/meshes/x.STL``, absolute) are resolved
  against the URDF's folder and replaced by absolute paths.
"""

from __future__ import annotations

import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

FREE_JOINT_NAME = "floating_base_joint"

# URDF joint types MuJoCo's importer maps onto free/hinge/slide joints (or none, for fixed).
_URDF_JOINT_TYPES = ("revolute", "continuous", "prismatic", "fixed", "floating")
_JOINT_TYPE_NAMES = {
    mujoco.mjtJoint.mjJNT_FREE: "free",
    mujoco.mjtJoint.mjJNT_BALL: "ball",
    mujoco.mjtJoint.mjJNT_SLIDE: "slide",
    mujoco.mjtJoint.mjJNT_HINGE: "hinge",
}


@dataclass(frozen=True)
class JointInfo:
    """The non-free joints of a model, in qpos order.

    names: (DOF,) joint names; types: (DOF,) "hinge" or "slide";
    lower, upper: (DOF,) float64 limits, -inf / +inf where a joint is unlimited.
    """

    names: tuple[str, ...]
    types: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray


def load_robot_model(
    path: str | Path, *, replace_cylinders_with_capsules: bool = False
) -> mujoco.MjModel:
    """Load a URDF or MJCF file as an MjModel whose first joint is a free base joint.

    The file kind is decided by the XML root element (``<robot>``: URDF, ``<mujoco>``: MJCF).
    A free joint named ``floating_base_joint`` is added to the root body (the single child of
    the world body) when the model has none; keyframes are extended to match.

    replace_cylinders_with_capsules: every cylinder geom becomes a capsule following the
    IsaacLab/PhysX convention: same radius and same half-height of the straight part, so each
    capsule is longer than its cylinder by one radius at each end (geom size is unchanged).

    Raises FileNotFoundError for a missing file, ValueError (naming the file) for an unreadable
    or invalid one, a model with several root bodies, or a joint that is not free/hinge/slide.
    """
    return load_kept_robot_model(path, replace_cylinders_with_capsules=replace_cylinders_with_capsules)[0]


def load_kept_robot_model(path: str | Path, *, replace_cylinders_with_capsules: bool = False) -> tuple[mujoco.MjModel, Path]:
    """(load_robot_model's model, the binary model file it was loaded from: robot_model_file)."""
    options = dict(replace_cylinders_with_capsules=replace_cylinders_with_capsules)
    file = robot_model_file(path, **options)
    try:
        return mujoco.MjModel.from_binary_path(str(file)), file
    except ValueError:  # a broken kept file: compiled again
        file.unlink(missing_ok=True)
        file = robot_model_file(path, **options)
        return mujoco.MjModel.from_binary_path(str(file)), file


def robot_model_file(path: str | Path, *, replace_cylinders_with_capsules: bool = False) -> Path:
    """The binary model file (mj_saveModel) of load_robot_model's model, kept in
    cache.geometry_folder() as robot-{digest}.mjb, digest of the robot file, every file it
    references (meshes, textures, height fields, skins, MJCF includes), the options, MuJoCo's
    version and this module's source: compiled (about a second for the G1's meshes) and written
    on first use, a later process loads it (a tenth of that). Where the cache folder cannot be
    written, a temporary file. Same arguments and errors as load_robot_model."""
    from ..cache import geometry_folder, key_digest
    from ..files import write_atomic_file

    spec = load_robot_spec(path, replace_cylinders_with_capsules=replace_cylinders_with_capsules)
    path = Path(path).expanduser().resolve()
    sources = [path, *_referenced_files(spec, path), Path(__file__)]
    digest = key_digest("robot", [mujoco.__version__, replace_cylinders_with_capsules, *map(str, sources)], sources)
    model = None
    for folder in (geometry_folder(), Path(tempfile.gettempdir()) / "omniretarget_jax"):
        kept = folder / f"robot-{digest}.mjb"
        if kept.is_file():
            return kept
        if model is None:
            model = _compile(spec, path)
            _check_joints(model, path)
        try:
            return write_atomic_file(kept, lambda temporary: mujoco.mj_saveModel(model, str(temporary), None))
        except OSError:
            continue
    raise OSError(f"no folder to keep the compiled model of {path} in")


def _referenced_files(spec: mujoco.MjSpec, path: Path) -> list[Path]:
    """The files that spec (of the robot file at path) reads when compiled and that exist:
    meshes, skins (meshdir), textures (texturedir), height fields (assets at the file's
    folder), and the MJCF's <include> files, recursively."""
    base = Path(spec.modelfiledir or path.parent)
    found = [base / spec.meshdir / item.file for item in [*spec.meshes, *spec.skins] if item.file]
    found += [base / spec.texturedir / item.file for item in spec.textures if item.file]
    found += [base / item.file for item in spec.hfields if item.file]
    pending = [path]
    while pending:
        try:
            root = ET.parse(pending.pop()).getroot()
        except (OSError, ET.ParseError):
            continue
        for include in root.iter("include"):
            included = path.parent / include.get("file", "")
            if included.is_file() and included not in found:
                found.append(included)
                pending.append(included)
    return sorted({file for file in found if file.is_file()})


def load_robot_spec(
    path: str | Path, *, replace_cylinders_with_capsules: bool = False
) -> mujoco.MjSpec:
    """The MjSpec of a URDF or MJCF file with the free base added, not compiled: what
    load_robot_model compiles, for callers that add to the model (a floor and lights for
    rendering). Same arguments and errors as load_robot_model."""
    path = Path(path).expanduser().resolve()
    if not path.is_file():
        raise FileNotFoundError(f"robot model file not found: {path}")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as err:
        raise ValueError(f"robot model file {path} is not valid XML: {err}") from err

    if root.tag == "robot":
        spec = _urdf_spec(root, path)
    elif root.tag == "mujoco":
        try:
            spec = mujoco.MjSpec.from_file(str(path))
        except Exception as err:
            raise ValueError(f"MuJoCo could not read {path}: {err}") from err
    else:
        raise ValueError(
            f"robot model file {path} has root element <{root.tag}>; expected <robot> (URDF) "
            "or <mujoco> (MJCF)"
        )

    if replace_cylinders_with_capsules:
        for geom in spec.geoms:
            if geom.type == mujoco.mjtGeom.mjGEOM_CYLINDER:
                geom.type = mujoco.mjtGeom.mjGEOM_CAPSULE

    _add_free_base(spec, path)
    return spec


def joint_info(model: mujoco.MjModel) -> JointInfo:
    """Names, types and limits of the non-free joints, in qpos order."""
    ids = [
        j
        for j in np.argsort(model.jnt_qposadr, kind="stable")
        if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_FREE
    ]
    lower = np.full(len(ids), -np.inf)
    upper = np.full(len(ids), np.inf)
    for k, j in enumerate(ids):
        if model.jnt_limited[j]:
            lower[k], upper[k] = model.jnt_range[j]
    return JointInfo(
        names=tuple(model.joint(j).name for j in ids),
        types=tuple(_JOINT_TYPE_NAMES[int(model.jnt_type[j])] for j in ids),
        lower=lower,
        upper=upper,
    )


def body_names(model: mujoco.MjModel) -> list[str]:
    """All body names, indexed by body id (the world body first)."""
    return [model.body(i).name for i in range(model.nbody)]


def neutral_joint_pose(model: mujoco.MjModel) -> np.ndarray:
    """(DOF,) the joint part of qpos0, clipped into the joint limits."""
    info = joint_info(model)
    q = np.asarray(model.qpos0[7:], dtype=np.float64).copy()
    return np.clip(q, info.lower, info.upper)


def detect_robot_height(model: mujoco.MjModel) -> float:
    """Standing height (m): highest minus lowest geom point at qpos0 with neutral joints.

    Uses the true extents of every geom attached to a robot body (visual and collision):
    mesh vertices, and analytic extents of spheres, capsules, cylinders, boxes and
    ellipsoids; other kinds (height fields, SDFs) use their axis-aligned box. Planes and geoms
    of the world body are skipped.
    """
    data = mujoco.MjData(model)
    data.qpos[:] = model.qpos0
    data.qpos[7:] = neutral_joint_pose(model)
    mujoco.mj_kinematics(model, data)

    lows, highs = [], []
    for g in range(model.ngeom):
        kind = model.geom_type[g]
        if model.geom_bodyid[g] == 0 or kind == mujoco.mjtGeom.mjGEOM_PLANE:
            continue
        center = data.geom_xpos[g]
        rot = data.geom_xmat[g].reshape(3, 3)
        size = model.geom_size[g]
        if kind == mujoco.mjtGeom.mjGEOM_MESH and model.geom_dataid[g] >= 0:
            mesh = model.geom_dataid[g]
            start, count = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
            z = center[2] + model.mesh_vert[start : start + count] @ rot[2]
            lows.append(z.min())
            highs.append(z.max())
            continue
        axis_z = abs(rot[2, 2])
        if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
            half = size[0]
        elif kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
            half = axis_z * size[1] + size[0]
        elif kind == mujoco.mjtGeom.mjGEOM_CYLINDER:
            half = axis_z * size[1] + size[0] * np.sqrt(max(0.0, 1.0 - axis_z**2))
        elif kind == mujoco.mjtGeom.mjGEOM_BOX:
            half = np.abs(rot[2]) @ size
        elif kind == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
            half = np.sqrt(np.sum((rot[2] * size) ** 2))
        else:
            aabb = model.geom_aabb[g]
            center = center + rot @ aabb[:3]
            half = np.abs(rot[2]) @ aabb[3:]
        lows.append(center[2] - half)
        highs.append(center[2] + half)
    if not lows:
        raise ValueError("model has no robot geoms to measure a height from")
    return float(max(highs) - min(lows))


def _urdf_spec(robot: ET.Element, path: Path) -> mujoco.MjSpec:
    """MjSpec of a parsed URDF (root element robot): static links and visuals kept, meshes
    resolved to absolute paths."""
    for joint in robot.iter("joint"):
        kind = joint.get("type")
        if kind not in _URDF_JOINT_TYPES:
            raise ValueError(
                f"joint {joint.get('name')!r} in {path} has type {kind!r}; supported URDF joint "
                f"types are {', '.join(_URDF_JOINT_TYPES)}"
            )
    mj = robot.find("mujoco")
    if mj is None:
        mj = ET.SubElement(robot, "mujoco")
    compiler = mj.find("compiler")
    if compiler is None:
        compiler = ET.SubElement(mj, "compiler")
    compiler.set("fusestatic", "false")
    compiler.set("discardvisual", "false")
    compiler.set("strippath", "false")
    try:
        spec = mujoco.MjSpec.from_string(ET.tostring(robot, encoding="unicode"))
    except Exception as err:
        raise ValueError(f"MuJoCo could not read URDF {path}: {err}") from err
    spec.modelfiledir = str(path.parent) + "/"
    meshdir = path.parent / (compiler.get("meshdir") or "")
    for mesh in spec.meshes:
        found = _find_mesh_file(mesh.file, path.parent, meshdir)
        if found is not None:
            mesh.file = str(found)
    return spec


def _find_mesh_file(name: str, urdf_dir: Path, meshdir: Path) -> Path | None:
    """Absolute path of a URDF mesh reference, or None when no candidate exists."""
    if not name:
        return None
    rel = name
    for scheme in ("package://", "file://", "model://"):
        if rel.startswith(scheme):
            rel = rel[len(scheme) :]
            if scheme != "file://":
                rel = rel.split("/", 1)[1] if "/" in rel else rel  # drop the package name
            break
    candidates = [Path(rel)] if Path(rel).is_absolute() else []
    candidates += [meshdir / rel, urdf_dir / rel, urdf_dir.parent / rel]
    base = Path(rel).name
    candidates += [meshdir / base, urdf_dir / "meshes" / base, urdf_dir / base]
    for cand in candidates:
        if cand.is_file():
            return cand.resolve()
    return None


def _add_free_base(spec: mujoco.MjSpec, path: Path) -> None:
    """Give the single root body a free joint when it has none (keyframes extended).

    Empty root bodies (no geoms, joints, sites or children, e.g. Apollo's ``world_link``
    marker) are removed first.
    """
    for body in list(spec.worldbody.bodies):
        if not (body.geoms or body.joints or body.sites or body.bodies):
            spec.delete(body)
    roots = list(spec.worldbody.bodies)
    if len(roots) != 1:
        names = [b.name for b in roots]
        raise ValueError(
            f"robot model {path} must have exactly one root body under the world, found "
            f"{len(roots)}: {names}"
        )
    root = roots[0]
    joints = list(root.joints)
    if joints and joints[0].type == mujoco.mjtJoint.mjJNT_FREE:
        return
    if joints:
        raise ValueError(
            f"root body {root.name!r} of {path} has joints ({', '.join(j.name for j in joints)}) "
            "but no leading free joint; cannot add a floating base"
        )
    keys = [k for k in spec.keys if len(k.qpos) or len(k.qvel)]
    if keys:
        fixed = _compile(spec.copy(), path)
        base = np.concatenate([fixed.body_pos[1], fixed.body_quat[1]])
    root.add_freejoint(name=FREE_JOINT_NAME)
    for key in keys:
        if len(key.qpos):
            key.qpos = np.concatenate([base, key.qpos])
        if len(key.qvel):
            key.qvel = np.concatenate([np.zeros(6), key.qvel])


def _compile(spec: mujoco.MjSpec, path: Path) -> mujoco.MjModel:
    try:
        return spec.compile()
    except Exception as err:
        raise ValueError(f"MuJoCo could not compile {path}: {err}") from err


def _check_joints(model: mujoco.MjModel, path: Path) -> None:
    """Joint 0 must be the free base joint; every other joint hinge or slide."""
    if model.njnt == 0 or model.jnt_type[0] != mujoco.mjtJoint.mjJNT_FREE or model.jnt_qposadr[0]:
        raise ValueError(f"robot model {path}: the first joint must be the free base joint")
    for j in range(1, model.njnt):
        kind = int(model.jnt_type[j])
        if kind not in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE):
            raise ValueError(
                f"joint {model.joint(j).name!r} in {path} is a {_JOINT_TYPE_NAMES[kind]} joint; "
                "only hinge and slide joints are supported besides the free base"
            )
