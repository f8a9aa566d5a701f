"""Acclaim ASF/AMC motion capture (the CMU database): an ASF skeleton file and AMC frames.

ASF (the skeleton), sections starting with ':' (lines after '#' are comments):

- ``:units``: ``mass m``, ``length s``, ``angle deg|rad`` (defaults 1, deg). A length value v
  is v / s file units; CMU files use inches (``length 0.45``: metres = v / 0.45 * 0.0254).
- ``:root``: ``order`` (the root's AMC values, e.g. TX TY TZ RX RY RZ), ``axis`` (its rotation
  order, e.g. XYZ), ``position`` and ``orientation`` (rest values).
- ``:bonedata``: ``begin`` ... ``end`` blocks with ``name``, ``direction`` (unit vector, world
  rest frame), ``length``, ``axis ax ay az ORDER`` (the bone's local frame), ``dof`` (some of
  rx ry rz, in AMC value order); ``id``, ``limits``, ``bodymass``, ``cofmass`` are read past.
- ``:hierarchy``: ``begin``, lines ``parent child child ...``, ``end``.

Other sections (``:version``, ``:name``, ``:documentation``, ...) are skipped.

AMC (the motion): header lines starting with ':' or '#', then per frame a line holding the
frame number and one line ``bone v1 v2 ...`` per bone with dofs (and the root), the values in
the bone's dof order (the root's in ``:root order``).

Kinematics (the file's +Y-up world, file units). Euler angles in an order such as "XYZ" are
applied about fixed axes in that order: R = Rz(az) @ Ry(ay) @ Rx(ax). A bone's frame C is its
``axis``; its motion M the rotations of its dof values applied in dof order (rx ry rz ->
Rz @ Ry @ Rx). The bone's world rotation is L = L_parent @ C @ M @ C^-1 and its end point
end = end_parent + L @ direction * length. The root is a bone of no length with C from
``orientation`` (in the ``axis`` order) and its end at ``position`` + (TX, TY, TZ).

Targets: "root" and each bone's end, named after the bone (CMU "lfemur" is the knee, "ltibia"
the ankle, "lfoot" the ball of the foot, "ltoes" the toe tip), the root first, then the bones
depth first in :hierarchy order. Converted to metres and +Z up ((x, y, z) -> (z, x, y)).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ..motion import MotionData
from .base import DataSource
from .bvh import axis_rotation
from .joint_positions import UNITS, Y_UP_TO_Z_UP, check_up_axis, to_project_frame
from .registry import register

LENGTH_UNITS = {"in": 0.0254, **UNITS}  # metres per unit of ASF length / :units length
ROTATION_DOFS = ("rx", "ry", "rz")
ROOT_DOFS = ("TX", "TY", "TZ", "RX", "RY", "RZ")
BONE_KEYS = ("id", "name", "direction", "length", "axis", "dof", "limits", "bodymass", "cofmass")
CMU_FRAMERATE = 120.0


@dataclass(frozen=True)
class AsfBone:
    """One ASF bone: direction (3,) unit vector and length (file units), axis (3,) angles in
    degrees with their order ("XYZ"), dof (rotation dofs in AMC value order)."""

    name: str
    direction: np.ndarray
    length: float
    axis: np.ndarray
    axis_order: str
    dof: tuple[str, ...]


@dataclass(frozen=True)
class AsfSkeleton:
    """A parsed ASF file. length_scale: file length values per file unit (:units length);
    degrees: angles in degrees (else radians); root_order: the root's AMC value order;
    root_axis: its rotation order; root_position (3,), root_orientation (3,) rest values (degrees);
    bones by name; parents: {bone: parent} ("root" for the root's children); order: bones depth
    first from the root."""

    length_scale: float
    degrees: bool
    root_order: tuple[str, ...]
    root_axis: str
    root_position: np.ndarray
    root_orientation: np.ndarray
    bones: dict[str, AsfBone]
    parents: dict[str, str]
    order: tuple[str, ...]


def euler_matrix(angles: np.ndarray, order: str) -> np.ndarray:
    """Rotations (T, 3, 3) from angles (T, 3) in degrees, listed as (x, y, z), applied about fixed
    axes in order ("XYZ": Rz @ Ry @ Rx)."""
    angles = np.asarray(angles, dtype=np.float64)
    result = np.broadcast_to(np.eye(3), angles.shape[:-1] + (3, 3))
    for letter in order:
        result = axis_rotation(letter, angles[..., "XYZ".index(letter)]) @ result
    return result


def _lines(text: str) -> list[tuple[int, list[str]]]:
    """(1-based line number, tokens) of the non-empty lines, '#' comments removed."""
    out = []
    for number, line in enumerate(text.splitlines(), start=1):
        tokens = line.split("#", 1)[0].split()
        if tokens:
            out.append((number, tokens))
    return out


def _numbers(tokens: list[str], count: int, what: str, where: str) -> np.ndarray:
    if len(tokens) != count:
        raise ValueError(f"{where}: {what} needs {count} numbers, got {len(tokens)}: {' '.join(tokens)!r}")
    try:
        values = np.array([float(t) for t in tokens])
    except ValueError:
        raise ValueError(f"{where}: {what}: non-numeric value in {' '.join(tokens)!r}") from None
    if not np.isfinite(values).all():
        raise ValueError(f"{where}: {what}: non-finite value in {' '.join(tokens)!r}")
    return values


def _order(token: str, where: str, what: str) -> str:
    order = token.upper()
    if sorted(order) != ["X", "Y", "Z"]:
        raise ValueError(f"{where}: {what} must be a rotation order such as XYZ, got {token!r}")
    return order


def parse_asf(text: str, path: str = "<asf>") -> AsfSkeleton:
    """Parse ASF text; ValueError naming the file and line for any defect."""
    sections: dict[str, list[tuple[int, list[str]]]] = {}
    current = None
    for number, tokens in _lines(text):
        if tokens[0].startswith(":"):
            current = tokens[0][1:].lower()
            sections.setdefault(current, [])
            if tokens[1:]:
                sections[current].append((number, tokens[1:]))
        elif current is None:
            raise ValueError(f"{path}, line {number}: expected a ':section' keyword, got {tokens[0]!r}")
        else:
            sections[current].append((number, tokens))
    for required in ("root", "bonedata", "hierarchy"):
        if required not in sections:
            raise ValueError(f"{path}: no :{required} section")

    length_scale, degrees = 1.0, True
    for number, tokens in sections.get("units", []):
        where = f"{path}, line {number}"
        for key, value in zip(tokens[::2], tokens[1::2]):
            if key == "length":
                length_scale = float(_numbers([value], 1, ":units length", where)[0])
                if length_scale <= 0:
                    raise ValueError(f"{where}: :units length must be > 0, got {value}")
            elif key == "angle":
                if value.lower() not in ("deg", "rad"):
                    raise ValueError(f"{where}: :units angle must be deg or rad, got {value!r}")
                degrees = value.lower() == "deg"
        if len(tokens) % 2:
            raise ValueError(f"{where}: :units lines are 'name value' pairs, got {' '.join(tokens)!r}")
    to_degrees = 1.0 if degrees else 180.0 / np.pi

    root = {"order": None, "axis": "XYZ", "position": np.zeros(3), "orientation": np.zeros(3)}
    for number, tokens in sections["root"]:
        where, key = f"{path}, line {number}", tokens[0]
        if key == "order":
            order = tuple(t.upper() for t in tokens[1:])
            bad = [t for t in order if t not in ROOT_DOFS]
            if bad or len(set(order)) != len(order):
                raise ValueError(f"{where}: :root order must list distinct {list(ROOT_DOFS)}, got {tokens[1:]}")
            root["order"] = order
        elif key == "axis":
            root["axis"] = _order(tokens[1] if len(tokens) > 1 else "", where, ":root axis")
        elif key in ("position", "orientation"):
            root[key] = _numbers(tokens[1:], 3, f":root {key}", where)
        else:
            raise ValueError(f"{where}: unknown :root key {key!r}; known: order, axis, position, orientation")
    if root["order"] is None:
        raise ValueError(f"{path}: :root has no 'order' line")

    bones: dict[str, AsfBone] = {}
    block: dict | None = None
    for number, tokens in sections["bonedata"]:
        where, key = f"{path}, line {number}", tokens[0]
        if key == "begin":
            if block is not None:
                raise ValueError(f"{where}: 'begin' inside the bone block opened at line {block['line']}")
            block = {"line": number}
            continue
        if block is None:
            raise ValueError(f"{where}: {key!r} outside a begin ... end bone block")
        if key == "end":
            bone = _bone(block, path)
            if bone.name in bones:
                raise ValueError(f"{path}, line {block['line']}: bone {bone.name!r} defined twice")
            bones[bone.name] = bone
            block = None
        elif key.startswith("("):
            continue  # a limits line
        elif key not in BONE_KEYS:
            raise ValueError(f"{where}: unknown bone key {key!r}; known: {list(BONE_KEYS)}")
        elif key == "name":
            block["name"] = tokens[1] if len(tokens) == 2 else None
            if block["name"] is None:
                raise ValueError(f"{where}: 'name' takes one bone name, got {tokens[1:]}")
        elif key == "direction":
            block["direction"] = _numbers(tokens[1:], 3, "direction", where)
        elif key == "length":
            block["length"] = float(_numbers(tokens[1:], 1, "length", where)[0])
        elif key == "axis":
            if len(tokens) != 5:
                raise ValueError(f"{where}: 'axis' takes three angles and an order, got {tokens[1:]}")
            block["axis"] = _numbers(tokens[1:4], 3, "axis", where) * to_degrees
            block["axis_order"] = _order(tokens[4], where, "axis order")
        elif key == "dof":
            dof = tuple(t.lower() for t in tokens[1:])
            bad = [t for t in dof if t not in ROTATION_DOFS]
            if bad or len(set(dof)) != len(dof):
                raise ValueError(
                    f"{where}: dof must list distinct rotations {list(ROTATION_DOFS)}, got {tokens[1:]}"
                    " (translation and length dofs are not supported)"
                )
            block["dof"] = dof
    if block is not None:
        raise ValueError(f"{path}, line {block['line']}: bone block not closed by 'end'")
    if "root" in bones:
        raise ValueError(f"{path}: a bone is named 'root', the name of the :root")

    parents = _hierarchy(sections["hierarchy"], bones, path)
    children: dict[str, list[str]] = {}
    for child, parent in parents.items():
        children.setdefault(parent, []).append(child)
    order: list[str] = []
    stack = list(reversed(children.get("root", [])))
    while stack:
        bone = stack.pop()
        order.append(bone)
        stack.extend(reversed(children.get(bone, [])))
    unreached = [b for b in bones if b not in order]
    if unreached:
        raise ValueError(f"{path}: bones not connected to the root by :hierarchy: {unreached}")
    return AsfSkeleton(
        length_scale=length_scale,
        degrees=degrees,
        root_order=root["order"],
        root_axis=root["axis"],
        root_position=root["position"],
        root_orientation=root["orientation"] * to_degrees,
        bones=bones,
        parents=parents,
        order=tuple(order),
    )


def _bone(block: dict, path: str) -> AsfBone:
    """An AsfBone from a parsed begin ... end block."""
    where = f"{path}, line {block['line']}"
    for key in ("name", "direction", "length"):
        if key not in block:
            bone = f"bone {block['name']!r}" if "name" in block else "bone block"
            raise ValueError(f"{where}: {bone} has no {key!r}")
    direction = block["direction"]
    norm = np.linalg.norm(direction)
    if block["length"] < 0 or (block["length"] > 0 and norm == 0):
        raise ValueError(f"{where}: bone {block['name']!r} needs length >= 0 and a non-zero direction")
    return AsfBone(
        name=block["name"],
        direction=direction / norm if norm > 0 else direction,
        length=block["length"],
        axis=block.get("axis", np.zeros(3)),
        axis_order=block.get("axis_order", "XYZ"),
        dof=block.get("dof", ()),
    )


def _hierarchy(lines: list[tuple[int, list[str]]], bones: dict, path: str) -> dict[str, str]:
    """{child: parent} from the :hierarchy lines."""
    parents: dict[str, str] = {}
    opened = False
    for number, tokens in lines:
        where = f"{path}, line {number}"
        if tokens == ["begin"]:
            opened = True
            continue
        if tokens == ["end"]:
            break
        if not opened:
            raise ValueError(f"{where}: :hierarchy lines must follow 'begin'")
        for name in tokens:
            if name != "root" and name not in bones:
                raise ValueError(f"{where}: :hierarchy names {name!r}, which no :bonedata block defines")
        parent, children = tokens[0], tokens[1:]
        for child in children:
            if child == "root":
                raise ValueError(f"{where}: the root cannot be a child")
            if child in parents:
                raise ValueError(f"{where}: bone {child!r} has two parents ({parents[child]!r}, {parent!r})")
            parents[child] = parent
    return parents


def parse_amc(text: str, skeleton: AsfSkeleton, path: str = "<amc>") -> dict[str, np.ndarray]:
    """The AMC frames as {bone or "root": values (T, dof count)} in file units and degrees;
    ValueError naming the file, line and frame for any defect."""
    wanted = {"root": len(skeleton.root_order)}
    wanted.update({name: len(b.dof) for name, b in skeleton.bones.items() if b.dof})
    frames: list[dict[str, np.ndarray]] = []
    labels: list[str] = []
    for number, tokens in _lines(text):
        where = f"{path}, line {number}"
        if tokens[0].startswith(":"):
            keyword = tokens[0].upper()
            if keyword in (":DEGREES", ":RADIANS") and (keyword == ":DEGREES") != skeleton.degrees:
                raise ValueError(f"{where}: {tokens[0]} contradicts the skeleton's :units angle")
            continue
        if len(tokens) == 1 and tokens[0].isdigit():
            frames.append({})
            labels.append(tokens[0])
            continue
        if not frames:
            raise ValueError(f"{where}: bone values before the first frame number")
        name = tokens[0]
        if name not in wanted:
            known = "" if name in skeleton.bones else "; no such bone in the skeleton"
            raise ValueError(f"{where}: frame {labels[-1]}: {name!r} has no dofs in the skeleton{known}")
        if name in frames[-1]:
            raise ValueError(f"{where}: frame {labels[-1]}: {name!r} appears twice")
        frames[-1][name] = _numbers(tokens[1:], wanted[name], f"frame {labels[-1]}: {name}", where)
    if not frames:
        raise ValueError(f"{path}: no frames (a frame starts with a line holding its number)")
    for frame, label in zip(frames, labels):
        missing = [name for name in wanted if name not in frame]
        if missing:
            raise ValueError(f"{path}: frame {label} lacks values for {missing}")
    scale = 1.0 if skeleton.degrees else 180.0 / np.pi
    values = {name: np.stack([frame[name] for frame in frames]) for name in wanted}
    for name in values:
        if name != "root":
            values[name] = values[name] * scale
    rotation_columns = [i for i, dof in enumerate(skeleton.root_order) if dof.startswith("R")]
    values["root"][:, rotation_columns] *= scale
    return values


def forward_kinematics(skeleton: AsfSkeleton, values: dict[str, np.ndarray]) -> tuple[list[str], np.ndarray, np.ndarray]:
    """(names, end points (T, J, 3), world rotations (T, J, 3, 3)) in the file's frame and
    length units (lengths divided by :units length); names: "root", then skeleton.order."""
    root_values = values["root"]
    num_frames = root_values.shape[0]
    column = {dof: i for i, dof in enumerate(skeleton.root_order)}

    def root_part(letters: str) -> np.ndarray:
        return np.stack(
            [root_values[:, column[d]] if d in column else np.zeros(num_frames) for d in letters], axis=-1
        )

    c_root = euler_matrix(skeleton.root_orientation, skeleton.root_axis)
    m_root = euler_matrix(root_part(("RX", "RY", "RZ")), skeleton.root_axis)
    rotation = {"root": c_root @ m_root @ c_root.T}
    end = {"root": (skeleton.root_position + root_part(("TX", "TY", "TZ"))) / skeleton.length_scale}
    for name in skeleton.order:
        bone = skeleton.bones[name]
        parent = skeleton.parents[name]
        motion = np.broadcast_to(np.eye(3), (num_frames, 3, 3))
        for k, dof in enumerate(bone.dof):
            motion = axis_rotation(dof[1].upper(), values[name][:, k]) @ motion
        frame = euler_matrix(bone.axis, bone.axis_order)
        rotation[name] = rotation[parent] @ frame @ motion @ frame.T
        offset = bone.direction * bone.length / skeleton.length_scale
        end[name] = end[parent] + np.einsum("tab,b->ta", rotation[name], offset)
    names = ["root", *skeleton.order]
    return names, np.stack([end[n] for n in names], axis=1), np.stack([rotation[n] for n in names], axis=1)


def default_asf_file(motion_file: Path) -> Path:
    """The skeleton beside an AMC file: <stem>.asf, else <subject>.asf for CMU's
    <subject>_<trial>.amc; FileNotFoundError naming both when neither exists."""
    tried = [motion_file.with_suffix(".asf")]
    if "_" in motion_file.stem:
        tried.append(motion_file.with_name(motion_file.stem.split("_")[0] + ".asf"))
    for candidate in tried:
        if candidate.is_file():
            return candidate
    raise FileNotFoundError(
        f"{motion_file}: no ASF skeleton found (tried {', '.join(str(t) for t in tried)}); give asf_file"
    )


@register("asf")
class AsfAmcSource(DataSource):
    """An AMC motion with its ASF skeleton as world positions (T, J, 3), metres, +Z up.

    motion_file: the .amc. asf_file: the skeleton (default: default_asf_file). units: the unit
    of ASF length values divided by ``:units length``, "in" (default, CMU), "m", "cm" or "mm".
    up_axis: "y" (default) or "z". framerate: frames per second (AMC files carry none; CMU: 120).
    metadata: "joint_orientations" (T, J, 4) wxyz world rotations in the +Z-up frame, "parents",
    "asf_file", "units", "up_axis"; root_translations and root_orientations from the root.
    """

    def __init__(
        self,
        motion_file: str | Path,
        asf_file: str | Path | None = None,
        units: str = "in",
        up_axis: str = "y",
        framerate: float = CMU_FRAMERATE,
    ):
        self.motion_file = Path(motion_file).expanduser()
        self.asf_file = None if asf_file is None else Path(asf_file).expanduser()
        self.units = units
        self.up_axis = up_axis
        self.framerate = framerate

    def load(self) -> MotionData:
        path = self.motion_file
        where = str(path)
        key = str(self.units).strip().lower()
        if key not in LENGTH_UNITS:
            raise ValueError(f"{where}: unknown units {self.units!r}; known: {sorted(LENGTH_UNITS)}")
        up_axis = check_up_axis(self.up_axis, where)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: AMC file not found")
        asf_path = self.asf_file if self.asf_file is not None else default_asf_file(path)
        if not asf_path.is_file():
            raise FileNotFoundError(f"{asf_path}: ASF file not found (the skeleton of {path})")
        skeleton = parse_asf(_read(asf_path, "ASF"), str(asf_path))
        values = parse_amc(_read(path, "AMC"), skeleton, where)
        names, positions, rotations = forward_kinematics(skeleton, values)
        positions = to_project_frame(positions, LENGTH_UNITS[key], up_axis)
        if up_axis == "y":
            rotations = Y_UP_TO_Z_UP @ rotations @ Y_UP_TO_Z_UP.T
        num_frames, num_joints = positions.shape[:2]
        xyzw = Rotation.from_matrix(rotations.reshape(-1, 3, 3)).as_quat().reshape(num_frames, num_joints, 4)
        wxyz = np.concatenate([xyzw[..., 3:], xyzw[..., :3]], axis=-1)
        index = {name: i for i, name in enumerate(names)}
        parents = np.array([-1] + [index[skeleton.parents[n]] for n in names[1:]], dtype=np.int64)
        return MotionData(
            positions=positions,
            target_names=tuple(names),
            framerate=self.framerate,
            root_orientations=wxyz[:, 0],
            root_translations=positions[:, 0],
            metadata={
                "source_format": "asf",
                "joint_orientations": wxyz,
                "parents": parents,
                "asf_file": str(asf_path),
                "units": key,
                "up_axis": up_axis,
            },
            source_path=where,
        )


def _read(path: Path, kind: str) -> str:
    try:
        return path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: cannot read the {kind} file: {exc}") from None
