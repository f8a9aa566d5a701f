"""Named joint positions: a (T, J, 3) array of world positions plus the J joint names.

Files read:

- ``clip.npy`` (T, J, 3) with names from ``joint_names`` (a list) or ``names_file``: a JSON file
  (a list of names, or an object with the list under "joint_names", "names", "target_names" or
  "joints", and optionally "framerate"/"fps"/"mocap_frame_rate", "units", "up_axis"), or a text
  file with one name per line (blank lines and lines starting with # skipped). Without either,
  ``<stem>.json`` or ``meta.json`` beside the .npy is used when present.
- ``clip.npz`` with positions under "positions", "joint_positions" or "global_joint_positions",
  names under "joint_names" or "names", and optionally "framerate"/"fps"/"mocap_frame_rate",
  "units", "up_axis".

Options given to the adapter win over what the files say. Defaults: units "m", up axis "z",
framerate 30 (with a warning) when nothing gives one.

Up axis: a +Y-up frame is turned into the project's +Z-up frame by the proper rotation
(x, y, z)_yup -> (z, x, y)_zup, a cyclic permutation of the axes (right-handed, det +1). A
+Y-up skeleton facing +Z with its left on +X (the usual Y-up convention of BVH, Mixamo and
SMPL) ends facing +X with its left on +Y and up +Z, the project's convention.
"""

from __future__ import annotations

import json
import warnings
import zipfile
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..motion import DEFAULT_FRAMERATE, MotionData
from .base import DataSource
from .registry import register, unsupported_file

UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
UP_AXES = ("y", "z")
POSITION_KEYS = ("positions", "joint_positions", "global_joint_positions")
NAME_KEYS = ("joint_names", "names", "target_names", "joints")
FRAMERATE_KEYS = ("framerate", "fps", "mocap_frame_rate")


def unit_scale(units: str, where: str) -> float:
    """Metres per unit for "m", "cm" or "mm"; ValueError naming where otherwise."""
    key = str(units).strip().lower()
    if key not in UNITS:
        raise ValueError(f"{where}: unknown units {units!r}; known: {sorted(UNITS)}")
    return UNITS[key]


def check_up_axis(up_axis: str, where: str) -> str:
    """The up axis as "y" or "z"; ValueError naming where otherwise."""
    key = str(up_axis).strip().lower()
    if key not in UP_AXES:
        raise ValueError(f"{where}: unknown up_axis {up_axis!r}; known: {list(UP_AXES)}")
    return key


def y_up_to_z_up(points: np.ndarray) -> np.ndarray:
    """Points (..., 3) from a +Y-up frame to the +Z-up frame: (x, y, z) -> (z, x, y)."""
    points = np.asarray(points)
    return points[..., [2, 0, 1]]


# The same change of frame as a rotation matrix: p_zup = Y_UP_TO_Z_UP @ p_yup.
Y_UP_TO_Z_UP = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def to_project_frame(positions: np.ndarray, scale: float, up_axis: str) -> np.ndarray:
    """Positions (T, J, 3) in file units and up axis -> metres, +Z up (float64)."""
    positions = np.asarray(positions, dtype=np.float64) * scale
    return y_up_to_z_up(positions) if up_axis == "y" else positions


def read_names_file(path: Path) -> tuple[list[str], dict]:
    """Names (J,) and any framerate/units/up_axis a names file holds (a dict, maybe empty)."""
    if not path.is_file():
        raise FileNotFoundError(f"{path}: names file not found")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: cannot read the names file: {exc}") from None
    if path.suffix.lower() != ".json":
        names = [line.strip() for line in text.splitlines()]
        return [n for n in names if n and not n.startswith("#")], {}
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: invalid JSON at line {exc.lineno}: {exc.msg}") from None
    extra: dict = {}
    if isinstance(data, dict):
        key = next((k for k in NAME_KEYS if k in data), None)
        if key is None:
            raise ValueError(
                f"{path}: no joint names; expected a list under one of {list(NAME_KEYS)},"
                f" found keys {sorted(data)}"
            )
        extra = {k: data[k] for k in (*FRAMERATE_KEYS, "units", "up_axis") if data.get(k) is not None}
        data = data[key]
    if not isinstance(data, list) or not all(isinstance(n, str) for n in data):
        raise ValueError(f"{path}: joint names must be a list of strings")
    return list(data), extra


def _framerate_from(values: dict) -> Any:
    """The first framerate entry of a dict (file keys), or None."""
    return next((values[k] for k in FRAMERATE_KEYS if values.get(k) is not None), None)


@register("joint_positions")
class JointPositionSource(DataSource):
    """World joint positions with names, from a .npy plus names or from a .npz.

    joint_names: (J,) names, overriding any in the files. names_file: JSON or text names file
    for a .npy. framerate: frames per second (overrides the file's). units: "m", "cm" or "mm"
    (default: the file's, else "m"). up_axis: "y" or "z" (default: the file's, else "z").
    """

    def __init__(
        self,
        motion_file: str | Path,
        joint_names: Sequence[str] | None = None,
        names_file: str | Path | None = None,
        framerate: float | None = None,
        units: str | None = None,
        up_axis: str | None = None,
    ):
        self.motion_file = Path(motion_file).expanduser()
        if isinstance(joint_names, str):
            raise ValueError(f"{self.motion_file}: joint_names must be a list of names, not a string")
        self.joint_names = None if joint_names is None else [str(n) for n in joint_names]
        self.names_file = None if names_file is None else Path(names_file).expanduser()
        self.framerate = framerate
        self.units = units
        self.up_axis = up_axis

    def load(self) -> MotionData:
        """Positions (T, J, 3) in metres, +Z up, with the joint names and framerate."""
        path = self.motion_file
        if not path.is_file():
            raise FileNotFoundError(f"{path}: motion file not found")
        suffix = path.suffix.lower()
        if suffix == ".npz":
            positions, names, info = self._read_npz(path)
        elif suffix == ".npy":
            positions, names, info = self._read_npy(path)
        else:
            raise unsupported_file(path, "joint_positions")

        if self.joint_names is not None:
            names = self.joint_names
        if names is None:
            raise ValueError(
                f"{path}: no joint names; pass joint_names or names_file"
                f" (neither {path.stem}.json nor meta.json is beside the file)"
            )
        if positions.ndim != 3 or positions.shape[-1] != 3:
            raise ValueError(f"{path}: positions must have shape (T, J, 3), got {positions.shape}")
        if len(names) != positions.shape[1]:
            raise ValueError(
                f"{path}: {len(names)} joint names for {positions.shape[1]} joints in the positions"
            )
        if positions.shape[0] < 2:
            raise ValueError(f"{path}: a motion needs at least 2 frames, got {positions.shape[0]}")

        units = self.units if self.units is not None else info.get("units", "m")
        up_axis = check_up_axis(self.up_axis if self.up_axis is not None else info.get("up_axis", "z"), str(path))
        scale = unit_scale(units, str(path))
        framerate = self.framerate if self.framerate is not None else _framerate_from(info)
        if framerate is None:
            warnings.warn(
                f"{path}: no framerate in the file or the options; assuming {DEFAULT_FRAMERATE:g}",
                stacklevel=2,
            )
            framerate = DEFAULT_FRAMERATE
        return MotionData(
            positions=to_project_frame(positions, scale, up_axis),
            target_names=tuple(names),
            framerate=framerate,
            metadata={"source_format": "joint_positions", "units": str(units), "up_axis": up_axis},
            source_path=str(path),
        )

    def _read_npy(self, path: Path) -> tuple[np.ndarray, list[str] | None, dict]:
        """Positions of a .npy, and names and info from the names file (or one beside it)."""
        array = _np_load(path)
        if hasattr(array, "files"):
            raise ValueError(f"{path}: a .npz archive with a .npy name; rename it to .npz")
        positions = _numeric(array, path, "positions")
        names_file = self.names_file
        if names_file is None and self.joint_names is None:
            for candidate in (path.with_suffix(".json"), path.parent / "meta.json"):
                if candidate.is_file():
                    names_file = candidate
                    break
        if names_file is None:
            return positions, None, {}
        names, info = read_names_file(names_file)
        return positions, names, info

    def _read_npz(self, path: Path) -> tuple[np.ndarray, list[str] | None, dict]:
        """Positions, names and info (framerate, units, up_axis) of a .npz."""
        archive = _np_load(path)
        if not hasattr(archive, "files"):
            raise ValueError(f"{path}: not a .npz archive (it holds a single array)")
        with archive:
            keys = sorted(archive.files)
            key = next((k for k in POSITION_KEYS if k in archive.files), None)
            if key is None:
                raise ValueError(
                    f"{path}: no joint positions; expected one of the keys {list(POSITION_KEYS)},"
                    f" found {keys}"
                )
            positions = _numeric(archive[key], path, key)
            names = None
            name_key = next((k for k in NAME_KEYS if k in archive.files), None)
            if name_key is not None:
                names = [str(n) for n in np.asarray(archive[name_key]).reshape(-1)]
            elif self.names_file is not None:
                names, _ = read_names_file(self.names_file)
            elif self.joint_names is None:
                raise ValueError(
                    f"{path}: no joint names; expected one of the keys {list(NAME_KEYS[:2])}"
                    f" (found {keys}), or pass joint_names or names_file"
                )
            info = {}
            for k in (*FRAMERATE_KEYS, "units", "up_axis"):
                if k in archive.files:
                    value = np.asarray(archive[k])
                    info[k] = value.item() if value.size == 1 else value
            if "units" in info:
                info["units"] = str(info["units"])
            if "up_axis" in info:
                info["up_axis"] = str(info["up_axis"])
            rate = _framerate_from(info)
            if rate is not None:
                try:
                    info = {**info, "framerate": float(rate)}
                except (TypeError, ValueError):
                    raise ValueError(f"{path}: framerate must be a number, got {rate!r}") from None
        return positions, names, info


def _np_load(path: Path):
    """np.load without pickles; errors name the file."""
    try:
        return np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise ValueError(f"{path}: cannot read as a NumPy file: {exc}") from None


def _numeric(array: Any, path: Path, key: str) -> np.ndarray:
    """The array as float64; ValueError naming the file and key for non-numeric data."""
    array = np.asarray(array)
    if not (np.issubdtype(array.dtype, np.integer) or np.issubdtype(array.dtype, np.floating)):
        raise ValueError(f"{path}: {key} must be numeric, got dtype {array.dtype}")
    return array.astype(np.float64)
