"""BVH motion capture files: hierarchy, channels, Euler rotations, forward kinematics.

A BVH file has a HIERARCHY section (ROOT / JOINT blocks with an OFFSET, a CHANNELS list, child
JOINTs and End Sites) and a MOTION section ("Frames: N", "Frame Time: dt", then N lines of
channel values, one frame per line, in the order the channels are declared).

Conventions of this reader:

- Rotation channels (degrees) are composed in the order they are listed, as intrinsic
  rotations: "Zrotation Xrotation Yrotation" gives R = Rz(z) @ Rx(x) @ Ry(y).
- A joint's local transform is (R, OFFSET + p), p the values of its position channels (0 for
  axes without one); world transforms chain from the root: X_j = X_parent(j) @ (R_j, t_j).
- ROOT and JOINT entries become targets under their names as listed (or with a "prefix:" such
  as "mixamorig:" removed when strip_prefix is on). An End Site becomes a target too, a point
  at its OFFSET in its parent's frame with no channels, named "<parent>_End"
  ("mixamorig:LeftToeBase" -> "LeftToeBase_End"): the toe tip of a foot that ends in one.
- Units (default "cm") are converted to metres; a +Y-up file (the default) to the project's +Z-up
  frame by (x, y, z) -> (z, x, y) (see data_sources.joint_positions.y_up_to_z_up).
- framerate = 1 / Frame Time, rounded to an integer when within 1e-4 of one (0.0333333 -> 30).

Names hold no spaces (one token after ROOT / JOINT).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ..motion import MotionData
from .base import DataSource
from .joint_positions import Y_UP_TO_Z_UP, check_up_axis, to_project_frame, unit_scale
from .registry import register

CHANNEL_NAMES = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")


@dataclass(frozen=True)
class BvhSkeleton:
    """The joints and End Sites of a BVH hierarchy, in file order (a parent before its children).

    names: (J,) names as in the file, "<parent>_End" for an End Site. parents: (J,) parent index, -1 for a root.
    offsets: (J, 3) OFFSET in the parent's frame, file units. channels: (J,) tuples of channel
    names in file order. first_channel: (J,) column of each joint's first channel in a frame.
    """

    names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    first_channel: np.ndarray

    @property
    def num_channels(self) -> int:
        return int(sum(len(c) for c in self.channels))


@dataclass(frozen=True)
class BvhClip:
    """A parsed BVH file: its skeleton, frames (T, C) of channel values, and the frame time (s)."""

    skeleton: BvhSkeleton
    frames: np.ndarray
    frame_time: float


class _Tokens:
    """Whitespace-separated tokens of the hierarchy section, each with its 1-based line number."""

    def __init__(self, lines: list[str], start: int, stop: int, path: str):
        self.items = [
            (token, number + 1)
            for number in range(start, stop)
            for token in lines[number].split()
        ]
        self.index = 0
        self.path = path
        self.end_line = stop + 1

    def error(self, message: str, line: int | None = None) -> ValueError:
        line = self.line if line is None else line
        return ValueError(f"{self.path}, line {line}: {message}")

    @property
    def line(self) -> int:
        if self.index < len(self.items):
            return self.items[self.index][1]
        return self.end_line

    def peek(self) -> str | None:
        return self.items[self.index][0] if self.index < len(self.items) else None

    def next(self, what: str) -> str:
        if self.index >= len(self.items):
            raise self.error(f"unexpected end of the hierarchy, expected {what}")
        token = self.items[self.index][0]
        self.index += 1
        return token

    def expect(self, word: str, context: str) -> None:
        line = self.line
        token = self.next(word)
        if token != word:
            raise self.error(f"expected {word} {context}, got {token!r}", line)

    def number(self, context: str) -> float:
        line = self.line
        token = self.next(f"a number {context}")
        try:
            value = float(token)
        except ValueError:
            raise self.error(f"expected a number {context}, got {token!r}", line) from None
        if not np.isfinite(value):
            raise self.error(f"non-finite number {token!r} {context}", line)
        return value


def parse_bvh(text: str, path: str = "<bvh>") -> BvhClip:
    """Parse BVH text into a BvhClip; ValueError naming the file and line for any defect."""
    lines = text.splitlines()
    content = [(i, line.strip()) for i, line in enumerate(lines) if line.strip()]
    if not content or content[0][1].split()[0] != "HIERARCHY":
        line = content[0][0] + 1 if content else 1
        raise ValueError(f"{path}, line {line}: a BVH file starts with HIERARCHY")
    motion_line = next((i for i, line in content if line.split()[0] == "MOTION"), None)
    if motion_line is None:
        raise ValueError(f"{path}: no MOTION section")
    skeleton = _parse_hierarchy(_Tokens(lines, content[0][0] + 1, motion_line, path))
    frames, frame_time = _parse_motion(lines, motion_line, skeleton, path)
    return BvhClip(skeleton, frames, frame_time)


def _parse_hierarchy(tokens: _Tokens) -> BvhSkeleton:
    """ROOT blocks until MOTION."""
    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[tuple[str, ...]] = []
    opened: list[tuple[str, int]] = []  # (joint name, line of its "{") of the open blocks

    def joint(kind: str, parent: int) -> None:
        name_line = tokens.line
        name = tokens.next(f"a {kind} name")
        if name in ("{", "}"):
            raise tokens.error(f"{kind} without a name", name_line)
        brace_line = tokens.line
        tokens.expect("{", f"after {kind} {name}")
        opened.append((name, brace_line))
        if tokens.peek() != "OFFSET":
            raise tokens.error(f"{kind} {name}: expected OFFSET, got {tokens.peek()!r}")
        tokens.next("OFFSET")
        offset = [tokens.number(f"in the OFFSET of {name}") for _ in range(3)]
        if tokens.peek() != "CHANNELS":
            raise tokens.error(f"{kind} {name}: expected CHANNELS, got {tokens.peek()!r}")
        tokens.next("CHANNELS")
        count_line = tokens.line
        count_token = tokens.next(f"the channel count of {name}")
        if not count_token.isdigit():
            raise tokens.error(f"{name}: channel count must be an integer, got {count_token!r}", count_line)
        own: list[str] = []
        for _ in range(int(count_token)):
            line = tokens.line
            channel = tokens.next(f"a channel name of {name}")
            if channel in ("JOINT", "End", "{", "}", "OFFSET", "CHANNELS"):
                raise tokens.error(
                    f"{name}: CHANNELS {count_token} lists only {len(own)} channel names", line
                )
            if channel not in CHANNEL_NAMES:
                raise tokens.error(
                    f"{name}: unknown channel {channel!r}; known: {list(CHANNEL_NAMES)}", line
                )
            if channel in own:
                raise tokens.error(f"{name}: channel {channel} listed twice", line)
            own.append(channel)
        index = len(names)
        names.append(name)
        parents.append(parent)
        offsets.append(offset)
        channels.append(tuple(own))
        while True:
            token = tokens.peek()
            if token == "JOINT":
                tokens.next("JOINT")
                joint("JOINT", index)
            elif token == "End":
                end_site(name, index)
            elif token == "}":
                tokens.next("}")
                opened.pop()
                return
            elif token is None:
                raise tokens.error(
                    f"unbalanced braces: {kind} {name} opened at line {opened[-1][1]}"
                    " is not closed before MOTION"
                )
            else:
                raise tokens.error(f"{kind} {name}: unexpected {token!r} (expected JOINT, End Site or }})")

    def end_site(parent_name: str, parent: int) -> None:
        tokens.next("End")
        tokens.expect("Site", f"after End in {parent_name}")
        brace_line = tokens.line
        tokens.expect("{", f"after End Site of {parent_name}")
        opened.append((f"End Site of {parent_name}", brace_line))
        tokens.expect("OFFSET", f"in the End Site of {parent_name}")
        offset = [tokens.number(f"in the End Site OFFSET of {parent_name}") for _ in range(3)]
        if tokens.peek() is None:
            raise tokens.error(
                f"unbalanced braces: End Site of {parent_name} opened at line {brace_line}"
                " is not closed before MOTION"
            )
        tokens.expect("}", f"to close the End Site of {parent_name}")
        opened.pop()
        names.append(f"{parent_name}_End")
        parents.append(parent)
        offsets.append(offset)
        channels.append(())

    while tokens.peek() is not None:
        token = tokens.next("ROOT")
        if token == "ROOT":
            joint("ROOT", -1)
        elif token == "JOINT":
            raise tokens.error("JOINT outside a ROOT block", tokens.items[tokens.index - 1][1])
        elif token == "}":
            raise tokens.error("unbalanced braces: '}' with no open ROOT or JOINT", tokens.items[tokens.index - 1][1])
        else:
            raise tokens.error(f"expected ROOT, got {token!r}", tokens.items[tokens.index - 1][1])
    if not names:
        raise tokens.error("the hierarchy has no ROOT")
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise ValueError(
            f"{tokens.path}: duplicate joint names in the hierarchy (End Sites are named"
            f" <parent>_End): {duplicates}"
        )
    counts = np.array([len(c) for c in channels], dtype=np.int64)
    return BvhSkeleton(
        names=tuple(names),
        parents=np.array(parents, dtype=np.int64),
        offsets=np.array(offsets, dtype=np.float64).reshape(-1, 3),
        channels=tuple(channels),
        first_channel=np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64),
    )


def _parse_motion(lines: list[str], motion_line: int, skeleton: BvhSkeleton, path: str) -> tuple[np.ndarray, float]:
    """The "Frames:" and "Frame Time:" header and the frame lines after MOTION."""
    rest = [(i, lines[i].strip()) for i in range(motion_line + 1, len(lines)) if lines[i].strip()]
    if len(rest) < 2:
        raise ValueError(f"{path}, line {motion_line + 1}: MOTION needs 'Frames:' and 'Frame Time:' lines")
    (frames_at, frames_text), (time_at, time_text) = rest[0], rest[1]
    if not frames_text.startswith("Frames:"):
        raise ValueError(f"{path}, line {frames_at + 1}: expected 'Frames: N', got {frames_text!r}")
    count_text = frames_text[len("Frames:"):].strip()
    if not count_text.isdigit():
        raise ValueError(f"{path}, line {frames_at + 1}: frame count must be an integer, got {count_text!r}")
    num_frames = int(count_text)
    if num_frames < 2:
        raise ValueError(f"{path}, line {frames_at + 1}: a motion needs at least 2 frames, the file declares {num_frames}")
    if not time_text.startswith("Frame Time:"):
        raise ValueError(f"{path}, line {time_at + 1}: expected 'Frame Time: seconds', got {time_text!r}")
    try:
        frame_time = float(time_text[len("Frame Time:"):])
    except ValueError:
        raise ValueError(f"{path}, line {time_at + 1}: frame time is not a number: {time_text!r}") from None
    if not np.isfinite(frame_time) or frame_time <= 0.0:
        raise ValueError(f"{path}, line {time_at + 1}: frame time must be > 0, got {frame_time}")

    data = rest[2:]
    if len(data) != num_frames:
        line = data[-1][0] + 1 if data else time_at + 1
        raise ValueError(
            f"{path}, line {line}: 'Frames: {num_frames}' (line {frames_at + 1}) but"
            f" {len(data)} frame lines follow"
        )
    width = skeleton.num_channels
    frames = np.empty((num_frames, width), dtype=np.float64)
    for row, (number, text) in enumerate(data):
        values = text.split()
        if len(values) != width:
            raise ValueError(
                f"{path}, line {number + 1}: frame {row} has {len(values)} values, the hierarchy"
                f" declares {width} channels"
            )
        try:
            frames[row] = np.array(values, dtype=np.float64)
        except ValueError:
            bad = next(v for v in values if not _is_float(v))
            raise ValueError(f"{path}, line {number + 1}: frame {row}: non-numeric value {bad!r}") from None
        if not np.isfinite(frames[row]).all():
            column = int(np.argmax(~np.isfinite(frames[row])))
            raise ValueError(
                f"{path}, line {number + 1}: frame {row}: non-finite value {values[column]!r}"
                f" ({_channel_label(skeleton, column)})"
            )
    return frames, frame_time


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _channel_label(skeleton: BvhSkeleton, column: int) -> str:
    """"<joint> <channel>" of a frame column."""
    joint = int(np.searchsorted(skeleton.first_channel, column, side="right") - 1)
    return f"{skeleton.names[joint]} {skeleton.channels[joint][column - skeleton.first_channel[joint]]}"


def axis_rotation(axis: str, degrees: np.ndarray) -> np.ndarray:
    """Rotation matrices (T, 3, 3) about "X", "Y" or "Z" by angles (T,) in degrees."""
    angle = np.deg2rad(np.asarray(degrees, dtype=np.float64))
    c, s = np.cos(angle), np.sin(angle)
    one, zero = np.ones_like(c), np.zeros_like(c)
    if axis == "X":
        rows = [[one, zero, zero], [zero, c, -s], [zero, s, c]]
    elif axis == "Y":
        rows = [[c, zero, s], [zero, one, zero], [-s, zero, c]]
    elif axis == "Z":
        rows = [[c, -s, zero], [s, c, zero], [zero, zero, one]]
    else:
        raise ValueError(f"unknown rotation axis {axis!r}")
    return np.stack([np.stack(row, axis=-1) for row in rows], axis=-2)


def forward_kinematics(skeleton: BvhSkeleton, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World joint positions (T, J, 3) and rotations (T, J, 3, 3) in the file's frame and units."""
    frames = np.asarray(frames, dtype=np.float64)
    num_frames = frames.shape[0]
    num_joints = len(skeleton.names)
    positions = np.zeros((num_frames, num_joints, 3))
    rotations = np.zeros((num_frames, num_joints, 3, 3))
    for j in range(num_joints):
        local_rotation = np.broadcast_to(np.eye(3), (num_frames, 3, 3))
        local_translation = np.broadcast_to(skeleton.offsets[j], (num_frames, 3)).copy()
        for k, channel in enumerate(skeleton.channels[j]):
            values = frames[:, skeleton.first_channel[j] + k]
            axis = "XYZ".index(channel[0])
            if channel.endswith("position"):
                local_translation[:, axis] += values
            else:
                local_rotation = local_rotation @ axis_rotation(channel[0], values)
        parent = skeleton.parents[j]
        if parent < 0:
            rotations[:, j] = local_rotation
            positions[:, j] = local_translation
        else:
            rotations[:, j] = rotations[:, parent] @ local_rotation
            positions[:, j] = positions[:, parent] + np.einsum(
                "tab,tb->ta", rotations[:, parent], local_translation
            )
    return positions, rotations


def strip_name_prefix(name: str) -> str:
    """"mixamorig:Hips" -> "Hips" (the text after the last ':'); names without one unchanged."""
    return name.rsplit(":", 1)[-1]


def _rounded_framerate(frame_time: float) -> float:
    rate = 1.0 / frame_time
    nearest = round(rate)
    return float(nearest) if nearest > 0 and abs(rate - nearest) <= 1e-4 * rate else rate


@register("bvh")
class BvhSource(DataSource):
    """A BVH file as world joint positions (T, J, 3), metres, +Z up.

    units: the file's length unit, "cm" (default), "m" or "mm". up_axis: "y" (default) or "z".
    framerate: overrides 1 / Frame Time. strip_prefix: remove "prefix:" from joint names.
    metadata: "joint_orientations" (T, J, 4) wxyz world rotations in the +Z-up frame,
    "original_names", "frame_time", "units", "up_axis"; root_translations = the first root's
    positions, root_orientations its world rotation.
    """

    def __init__(
        self,
        motion_file: str | Path,
        units: str = "cm",
        up_axis: str = "y",
        framerate: float | None = None,
        strip_prefix: bool = True,
    ):
        self.motion_file = Path(motion_file).expanduser()
        self.units = units
        self.up_axis = up_axis
        self.framerate = framerate
        self.strip_prefix = bool(strip_prefix)

    def load(self) -> MotionData:
        path = self.motion_file
        where = str(path)
        scale = unit_scale(self.units, where)
        up_axis = check_up_axis(self.up_axis, where)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: BVH file not found")
        try:
            text = path.read_text()
        except (OSError, UnicodeDecodeError) as exc:
            raise ValueError(f"{path}: cannot read the BVH file: {exc}") from None
        clip = parse_bvh(text, where)
        skeleton = clip.skeleton
        positions, rotations = forward_kinematics(skeleton, clip.frames)
        positions = to_project_frame(positions, scale, up_axis)
        if up_axis == "y":
            rotations = Y_UP_TO_Z_UP @ rotations @ Y_UP_TO_Z_UP.T
        names = list(skeleton.names)
        if self.strip_prefix:
            stripped = [strip_name_prefix(n) for n in names]
            clashes = sorted({n for n in stripped if stripped.count(n) > 1})
            if clashes:
                raise ValueError(
                    f"{path}: joint names clash once their prefixes are removed: {clashes};"
                    " pass strip_prefix=False"
                )
            names = stripped
        num_frames, num_joints = positions.shape[:2]
        xyzw = Rotation.from_matrix(rotations.reshape(-1, 3, 3)).as_quat().reshape(num_frames, num_joints, 4)
        wxyz = np.concatenate([xyzw[..., 3:], xyzw[..., :3]], axis=-1)
        framerate = self.framerate if self.framerate is not None else _rounded_framerate(clip.frame_time)
        return MotionData(
            positions=positions,
            target_names=tuple(names),
            framerate=framerate,
            root_orientations=wxyz[:, 0],
            root_translations=positions[:, 0],
            metadata={
                "source_format": "bvh",
                "joint_orientations": wxyz,
                "original_names": list(skeleton.names),
                "parents": skeleton.parents.copy(),
                "frame_time": clip.frame_time,
                "units": str(self.units),
                "up_axis": up_axis,
            },
            source_path=where,
        )
