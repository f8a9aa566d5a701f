"""Loading a user's SMPL-X body model file (never shipped with the project: it is licensed).

A model is SMPLX_NEUTRAL / SMPLX_MALE / SMPLX_FEMALE as .npz or .pkl, found in a model
directory (or its "smplx" subfolder) or given as a direct file path. Only what skeleton forward
kinematics and the source height need is kept:

    v_template   (V, 3)      rest mesh, V = 10475, SMPL-X body frame (+Y up, metres)
    shapedirs    (V, 3, S)   shape blend shapes, S = 10 or 300 (the file's first S components)
    exprdirs     (V, 3, E)   expression blend shapes, E = 10 or 100 (the file's last E), or 0
    j_regressor  (55, V)     dense numpy array or scipy sparse matrix
    parents      (55,)       kintree_table[0] with -1 for the root

The file's shapedirs last axis is split as 20 = 10 + 10 (SMPL-X v1.0), 400 = 300 + 100 (v1.1);
10 or 300 means shape components only.
"""

from __future__ import annotations

import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

GENDERS = ("neutral", "male", "female")
MODEL_EXTENSIONS = (".npz", ".pkl")
NUM_JOINTS = 55
_REQUIRED_KEYS = ("v_template", "shapedirs", "J_regressor", "kintree_table")
# shapedirs components in the file -> (shape components, expression components)
_SHAPE_SPLITS = {20: (10, 10), 400: (300, 100), 10: (10, 0), 300: (300, 0)}


@dataclass(frozen=True, eq=False)
class SmplxModel:
    """The parts of an SMPL-X model file that skeleton FK needs (numpy, host)."""

    v_template: np.ndarray  # (V, 3)
    shapedirs: np.ndarray  # (V, 3, S)
    exprdirs: np.ndarray  # (V, 3, E)
    j_regressor: Any  # (55, V) numpy array or scipy sparse matrix
    parents: np.ndarray  # (55,) int64, -1 for the root
    gender: str
    path: Path

    @property
    def num_betas(self) -> int:
        return int(self.shapedirs.shape[-1])

    @property
    def num_expression_coeffs(self) -> int:
        return int(self.exprdirs.shape[-1])

    @property
    def num_joints(self) -> int:
        return int(self.parents.shape[0])


def model_file_names(gender: str) -> list[str]:
    """The file names looked for, e.g. ["SMPLX_NEUTRAL.npz", "SMPLX_NEUTRAL.pkl"]."""
    gender = _check_gender(gender)
    return [f"SMPLX_{gender.upper()}{ext}" for ext in MODEL_EXTENSIONS]


def find_model_file(model_path: str | Path, gender: str = "neutral") -> Path:
    """The model file: model_path itself when it is a file, else SMPLX_<GENDER>.npz / .pkl in
    model_path or model_path/smplx (first found, .npz before .pkl). FileNotFoundError otherwise.
    """
    model_path = Path(model_path).expanduser()
    if model_path.is_file():
        return model_path
    names = model_file_names(gender)
    if not model_path.is_dir():
        raise FileNotFoundError(
            f"SMPL-X model directory {model_path} does not exist (looked for {', '.join(names)})"
        )
    for folder in (model_path, model_path / "smplx"):
        for name in names:
            if (folder / name).is_file():
                return folder / name
    raise FileNotFoundError(
        f"no SMPL-X {gender} model in {model_path} (looked for {', '.join(names)} there and in"
        f" {model_path / 'smplx'}); download the model from https://smpl-x.is.tue.mpg.de"
    )


def load_smplx_model(model_path: str | Path, gender: str = "neutral") -> SmplxModel:
    """Load an SMPL-X model from a directory (by gender) or a direct .npz / .pkl path."""
    path = find_model_file(model_path, gender)
    raw = _read_model_dict(path)
    arrays = {}
    for key in _REQUIRED_KEYS:
        if key not in raw:
            raise ValueError(f"{path}: SMPL-X model file lacks the key {key!r}")
        arrays[key] = raw[key]

    v_template = _float_array(path, "v_template", arrays["v_template"])
    if v_template.ndim != 2 or v_template.shape[1] != 3:
        raise ValueError(f"{path}: v_template must have shape (V, 3), got {v_template.shape}")
    num_vertices = v_template.shape[0]

    shapedirs = _float_array(path, "shapedirs", arrays["shapedirs"])
    if shapedirs.ndim != 3 or shapedirs.shape[:2] != (num_vertices, 3):
        raise ValueError(
            f"{path}: shapedirs must have shape ({num_vertices}, 3, S), got {shapedirs.shape}"
        )
    total = shapedirs.shape[2]
    if total not in _SHAPE_SPLITS:
        raise ValueError(
            f"{path}: shapedirs has {total} components; expected one of {sorted(_SHAPE_SPLITS)}"
            " (10 or 300 shape components, optionally followed by 10 or 100 expression ones)"
        )
    num_shape, num_expr = _SHAPE_SPLITS[total]

    j_regressor = _regressor(path, arrays["J_regressor"])
    if tuple(j_regressor.shape) != (NUM_JOINTS, num_vertices):
        raise ValueError(
            f"{path}: J_regressor must have shape ({NUM_JOINTS}, {num_vertices}),"
            f" got {tuple(j_regressor.shape)}"
        )

    parents = _parents(path, arrays["kintree_table"])
    gender_name = gender if Path(model_path).expanduser().is_dir() else _gender_of(path, gender)
    return SmplxModel(
        v_template=v_template,
        shapedirs=shapedirs[:, :, :num_shape],
        exprdirs=shapedirs[:, :, num_shape : num_shape + num_expr],
        j_regressor=j_regressor,
        parents=parents,
        gender=gender_name,
        path=path,
    )


def shaped_vertices(
    model: SmplxModel, betas: np.ndarray | None = None, expression: np.ndarray | None = None
) -> np.ndarray:
    """Rest mesh (V, 3) of the shape: v_template + shapedirs @ betas (+ exprdirs @ expression).

    betas / expression are cut or zero-padded to the model's component counts.
    """
    vertices = model.v_template.copy()
    if betas is not None:
        vertices += model.shapedirs @ fit_length(betas, model.num_betas)
    if expression is not None and model.num_expression_coeffs:
        vertices += model.exprdirs @ fit_length(expression, model.num_expression_coeffs)
    return vertices


def rest_height(model: SmplxModel, betas: np.ndarray | None = None) -> float:
    """Height of the shaped rest mesh: max y - min y of its vertices (body frame, +Y up)."""
    y = shaped_vertices(model, betas)[:, 1]
    return float(y.max() - y.min())


def fit_length(values: Any, length: int) -> np.ndarray:
    """values (N,) as float64 (length,): the first `length` of them, zero-padded."""
    values = np.asarray(values, dtype=np.float64).reshape(-1)[:length]
    return np.pad(values, (0, length - values.shape[0]))


def _check_gender(gender: str) -> str:
    gender = str(gender).lower()
    if gender not in GENDERS:
        raise ValueError(f"unknown SMPL-X gender {gender!r}; expected one of {list(GENDERS)}")
    return gender


def _gender_of(path: Path, requested: str) -> str:
    """Gender from a direct file name SMPLX_<GENDER>.*, else the requested one."""
    for gender in GENDERS:
        if path.stem.upper().endswith(gender.upper()):
            return gender
    return requested


def _read_model_dict(path: Path) -> dict:
    """Key -> value of an .npz or .pkl model file; ValueError naming the file when unreadable."""
    if path.suffix.lower() == ".npz":
        try:
            # allow_pickle: the user's own model file; real ones hold object entries (part2num).
            with np.load(path, allow_pickle=True) as data:
                return {key: _unwrap(data[key]) for key in data.files if key in _REQUIRED_KEYS}
        except Exception as exc:  # OSError, ValueError, zipfile.BadZipFile, ...
            raise ValueError(f"{path}: cannot read as an SMPL-X model .npz: {exc}") from None
    if path.suffix.lower() == ".pkl":
        try:
            with open(path, "rb") as f:
                data = pickle.load(f, encoding="latin1")
        except ModuleNotFoundError as exc:
            raise ValueError(
                f"{path}: this SMPL-X .pkl holds {exc.name!r} objects (chumpy), which cannot be"
                " loaded without that package; convert the .pkl to .npz (e.g. with the SMPL-X"
                " authors' conversion script, in an environment with chumpy) and pass the .npz"
            ) from None
        except Exception as exc:
            raise ValueError(f"{path}: cannot read as an SMPL-X model .pkl: {exc}") from None
        if not isinstance(data, dict):
            raise ValueError(f"{path}: expected a dict in the .pkl, got {type(data).__name__}")
        return {key: data[key] for key in _REQUIRED_KEYS if key in data}
    raise ValueError(f"{path}: SMPL-X model files are .npz or .pkl, got {path.suffix!r}")


def _unwrap(value: Any) -> Any:
    """A 0-d object array (e.g. a scipy sparse matrix saved with np.savez) -> its object."""
    if isinstance(value, np.ndarray) and value.dtype == object and value.shape == ():
        return value.item()
    return value


def _float_array(path: Path, key: str, value: Any) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{path}: {key} is not a numeric array: {exc}") from None
    if not np.isfinite(array).all():
        raise ValueError(f"{path}: {key} has non-finite values")
    return array


def _regressor(path: Path, value: Any) -> Any:
    """J_regressor as a scipy sparse matrix (kept sparse) or a dense float64 array."""
    if hasattr(value, "tocsr") and hasattr(value, "shape"):
        return value.tocsr().astype(np.float64)
    return _float_array(path, "J_regressor", value)


def _parents(path: Path, value: Any) -> np.ndarray:
    """Parents (55,) from kintree_table (2, 55): row 0 with the root's sentinel as -1."""
    table = np.asarray(value)
    if table.shape != (2, NUM_JOINTS) or not np.issubdtype(table.dtype, np.number):
        raise ValueError(
            f"{path}: kintree_table must be a (2, {NUM_JOINTS}) integer table, got {table.shape}"
        )
    index = np.arange(NUM_JOINTS)
    if not (table[1] == index).all():
        raise ValueError(f"{path}: kintree_table row 1 must be the joint indices 0..54")
    parents = table[0].astype(np.int64)
    parents[0] = -1  # the real files store the uint32 sentinel 4294967295
    if not (parents[1:] < index[1:]).all() or (parents[1:] < 0).any():
        raise ValueError(f"{path}: kintree_table parents must precede their children: {parents}")
    return parents
