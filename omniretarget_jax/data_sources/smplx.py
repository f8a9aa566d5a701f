"""SMPL-X motion files: joint positions (.npy, .npz) or raw AMASS stage-ii parameters (.npz).

Forms read by SmplxDataSource (registered as "smplx"):

- `.npy` (T, J, 3): world joint positions; names `default_target_names(J)` (the 22 SMPL-X body
  joints, then generated names); 30 frames/s.
- `.npz` with `global_joint_positions` (T, J, 3); optional `root_orient` (T, 3) axis-angle ->
  root_orientations, `trans` (T, 3) -> root_translations, `full_pose` (T, 165) -> metadata
  (and, from it, the body joints' world orientations in metadata["joint_orientations"]);
  framerate from `mocap_frame_rate` or `framerate`, else 30.
- AMASS stage-ii `.npz` (trans, poses or root_orient/pose_body/..., betas, gender,
  mocap_frame_rate): the project's JAX skeleton FK (body/skeleton.py) with the user's SMPL-X model
  from `model_directory`. Positions are the 22 body joints (SMPLX_BODY_JOINTS); their world
  orientations wxyz go to metadata["joint_orientations"] (T, 22, 4); root_orientations is the
  pelvis orientation, root_translations the world pelvis J0(betas) + trans (the raw `trans` is in
  metadata["trans"]); human_height is the height of the shaped rest mesh.

Coordinate frames: the SMPL-X body frame is +Y up; AMASS world frames are +Z up, and each frame's
root_orient maps the body frame to the world, so FK output is already +Z up (no conversion).

Gender (stage-ii): the `gender` argument picks the model file, SMPLX_<GENDER>.npz/.pkl, and
always wins; the default "neutral" uses the neutral model whatever the file says (the file's
gender is kept in metadata["file_gender"], with a warning when it names another gendered model).
gender="auto" uses the file's gender when that model is in model_directory, else neutral.

Betas (stage-ii): the file's first `num_betas`, or the `betas` argument when given; either is cut
or zero-padded to the model's shape components (10 or 300). Hand poses are full axis-angle.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..body.names import SMPLX_BODY_JOINTS, SMPLX_BODY_PARENTS
from ..body.smplx_model import GENDERS, find_model_file, fit_length, load_smplx_model, rest_height
from ..motion import DEFAULT_FRAMERATE, MotionData, default_target_names
from .base import DataSource
from .registry import register, unsupported_file

NUM_BODY = len(SMPLX_BODY_JOINTS)
FRAMERATE_KEYS = ("mocap_frame_rate", "framerate", "mocap_framerate")
# Stage-ii pose parts in SMPL-X joint order: key -> values per frame (3 per joint).
POSE_PARTS = {"root_orient": 3, "pose_body": 63, "pose_jaw": 3, "pose_eye": 6, "pose_hand": 90}
DIMENSIONS = {"T": "frames", "J": "joints", "B": "shape coefficients", "P": "pose values"}  # shape letters: any size


@register("smplx")
class SmplxDataSource(DataSource):
    """SMPL-X joints from a .npy / .npz file (see the module docstring for the forms).

    model_directory: folder with SMPLX_<GENDER>.npz/.pkl (or a model file); needed for stage-ii.
    gender: "neutral", "male", "female" or "auto". target_names_override: J names.
    betas: shape coefficients (N,) replacing the file's.
    """

    def __init__(
        self,
        motion_file: str | Path,
        model_directory: str | Path | None = None,
        gender: str = "neutral",
        target_names_override: Sequence[str] | None = None,
        betas: Sequence[float] | None = None,
    ) -> None:
        self.motion_file = Path(motion_file)
        self.model_directory = None if model_directory is None else Path(model_directory)
        self.gender = str(gender).lower()
        if self.gender not in GENDERS + ("auto",):
            raise ValueError(
                f"{self.motion_file}: unknown gender {gender!r};"
                f" expected one of {list(GENDERS) + ['auto']}"
            )
        if isinstance(target_names_override, str):
            raise ValueError(f"{self.motion_file}: target_names_override must be a list of names")
        self.target_names_override = (
            None if target_names_override is None else tuple(target_names_override)
        )
        self.betas = None if betas is None else _betas_argument(self.motion_file, betas)

    def load(self) -> MotionData:
        """Read the file into MotionData (positions (T, J, 3), metres, +Z up)."""
        path = self.motion_file
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such SMPL-X motion file")
        suffix = path.suffix.lower()
        if suffix == ".npy":
            fields = _load_npy(path)
        elif suffix == ".npz":
            data = _open_npz(path)
            try:
                if "global_joint_positions" in data.files:
                    fields = _load_global(path, data)
                elif "trans" in data.files and ("poses" in data.files or "pose_body" in data.files):
                    fields = self._load_stageii(path, data)
                else:
                    raise ValueError(
                        f"{path}: neither joint positions ('global_joint_positions') nor AMASS"
                        " stage-ii parameters ('trans' with 'poses' or 'root_orient'+'pose_body');"
                        f" keys present: {sorted(data.files)}"
                    )
            finally:
                data.close()
        else:
            raise unsupported_file(path, "smplx")

        num_targets = fields["positions"].shape[1]
        names = fields.pop("target_names", None) or default_target_names(num_targets)
        if self.target_names_override is not None:
            if len(self.target_names_override) != num_targets:
                raise ValueError(
                    f"{path}: target_names_override has {len(self.target_names_override)} names"
                    f" for {num_targets} joints"
                )
            names = self.target_names_override
        return MotionData(target_names=names, source_path=str(path), **fields)

    def _load_stageii(self, path: Path, data) -> dict:
        """FK of an AMASS stage-ii file with the user's model: the MotionData fields."""
        if "surface_model_type" in data.files:
            surface = _string(path, data, "surface_model_type")
            if surface.lower() != "smplx":
                raise ValueError(
                    f"{path}: surface_model_type is {surface!r}; only SMPL-X ('smplx') is read"
                )
        if self.model_directory is None:
            raise ValueError(
                f"{path}: an AMASS stage-ii file holds SMPL-X parameters, not joints; pass"
                " model_directory=<folder with SMPLX_NEUTRAL.npz> (the licensed SMPL-X model"
                " from https://smpl-x.is.tue.mpg.de; SMPLX_MALE.npz / SMPLX_FEMALE.npz for the"
                " other genders)"
            )

        trans = _array(path, data, "trans", ("T", 3))
        num_frames = _check_frames(path, trans.shape[0])
        if "poses" in data.files:
            poses = _array(path, data, "poses", (num_frames, 165))
            pose = poses.reshape(num_frames, 55, 3)
        else:
            # root (1 joint), body (21), jaw (1), eyes (2), hands (30): 55 joints in SMPL-X order
            pose = np.zeros((num_frames, 55, 3))
            start = 0
            for key, size in POSE_PARTS.items():
                required = key in ("root_orient", "pose_body")
                if required or key in data.files:
                    values = _array(path, data, key, (num_frames, size))
                    pose[:, start : start + size // 3] = values.reshape(num_frames, -1, 3)
                start += size // 3

        file_gender = _string(path, data, "gender").lower() if "gender" in data.files else None
        file_betas = np.zeros(0)
        if "betas" in data.files:
            file_betas = _array(path, data, "betas", ("B",))
            if "num_betas" in data.files:
                file_betas = file_betas[: int(_array(path, data, "num_betas", ()))]
        framerate = _framerate(path, data)

        model = load_smplx_model(self.model_directory, model_gender(self.gender, file_gender, self.model_directory))
        if file_gender in ("male", "female") and model.gender != file_gender:
            warnings.warn(
                f"{path}: fitted with the {file_gender} SMPL-X model, computed with"
                f" {model.path} ({model.gender}); pass gender='auto' or gender='{file_gender}'"
                f" with SMPLX_{file_gender.upper()}.npz in model_directory to match",
                stacklevel=3,
            )
        from ..body.skeleton import forward_kinematics, skeleton_from_model  # JAX, imported for SMPL-X files only

        betas = fit_length(file_betas if self.betas is None else self.betas, model.num_betas)
        skeleton = skeleton_from_model(model)
        joints, quats = forward_kinematics(skeleton, pose, betas, trans)
        joints = np.asarray(joints, dtype=np.float64)[:, :NUM_BODY]
        quats = np.asarray(quats, dtype=np.float64)[:, :NUM_BODY]
        return {
            "positions": joints,
            "target_names": SMPLX_BODY_JOINTS,
            "framerate": framerate,
            "root_orientations": quats[:, 0],
            "root_translations": joints[:, 0],
            "human_height": rest_height(model, betas),
            "metadata": {
                "format": "smplx_stageii",
                "joint_orientations": quats,
                "full_pose": pose.reshape(num_frames, 165),
                "trans": trans,
                "betas": betas,
                "gender": model.gender,
                "file_gender": file_gender,
                "model_path": str(model.path),
            },
        }


def model_gender(requested: str, file_gender: str | None, model_directory) -> str:
    """The gender whose model file to load: the requested one unless "auto"; for "auto" the
    file's gender when its model file exists in model_directory, else "neutral"."""
    if requested != "auto":
        return requested
    if file_gender in ("male", "female"):
        try:
            find_model_file(model_directory, file_gender)
            return file_gender
        except FileNotFoundError:
            pass
    return "neutral"


def _load_npy(path: Path) -> dict:
    """A .npy of positions (T, J, 3): the MotionData fields."""
    try:
        positions = np.load(path, allow_pickle=False)
    except Exception as exc:
        raise ValueError(f"{path}: cannot read as a .npy array: {exc}") from None
    positions = _checked(path, "positions", positions, ("T", "J", 3))
    _check_frames(path, positions.shape[0])
    return {"positions": positions, "framerate": DEFAULT_FRAMERATE, "metadata": {"format": "npy"}}


def _load_global(path: Path, data) -> dict:
    """An .npz with global_joint_positions (T, J, 3): the MotionData fields."""
    from ..body.skeleton import world_orientations  # JAX, imported for SMPL-X files only
    from ..rotations import quat_exp

    positions = _array(path, data, "global_joint_positions", ("T", "J", 3))
    num_frames = _check_frames(path, positions.shape[0])
    metadata: dict[str, Any] = {"format": "smplx_global_joint_positions"}
    orientations = None
    if "root_orient" in data.files:
        root_orient = _array(path, data, "root_orient", (num_frames, 3))
        orientations = np.asarray(quat_exp(root_orient), dtype=np.float64)
    translations = None
    if "trans" in data.files:
        translations = _array(path, data, "trans", (num_frames, 3))
    if "full_pose" in data.files:
        pose = _array(path, data, "full_pose", (num_frames, "P"))
        if pose.shape[1] % 3 or pose.shape[1] < 3 * NUM_BODY:
            raise ValueError(
                f"{path}: full_pose must have shape (T, 3 K) with K >= {NUM_BODY} joints,"
                f" got {pose.shape}"
            )
        metadata["full_pose"] = pose
        local = pose.reshape(num_frames, -1, 3)
        metadata["joint_orientations"] = np.asarray(
            world_orientations(local, SMPLX_BODY_PARENTS), dtype=np.float64
        )
    return {
        "positions": positions,
        "framerate": _framerate(path, data),
        "root_orientations": orientations,
        "root_translations": translations,
        "metadata": metadata,
    }


def _open_npz(path: Path):
    try:
        return np.load(path, allow_pickle=False)
    except Exception as exc:
        raise ValueError(f"{path}: cannot read as an .npz archive: {exc}") from None


def _array(path: Path, data, key: str, shape: tuple) -> np.ndarray:
    """data[key] as finite float64 of the given shape (a DIMENSIONS letter: any size); errors
    name file, key."""
    if key not in data.files:
        raise ValueError(f"{path}: missing key {key!r}; keys present: {sorted(data.files)}")
    try:
        value = data[key]
    except Exception as exc:
        raise ValueError(f"{path}: cannot read {key!r}: {exc}") from None
    return _checked(path, key, value, shape)


def _checked(path: Path, key: str, value: Any, shape: tuple) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        dtype = np.asarray(value).dtype
        raise ValueError(f"{path}: {key!r} is not numeric (dtype {dtype})") from None
    if array.ndim != len(shape) or any(
        isinstance(want, int) and got != want for got, want in zip(array.shape, shape)
    ):
        expected = "(" + ", ".join(map(str, shape)) + ")"
        named = [f"{s} {DIMENSIONS[s]}" for s in shape if isinstance(s, str)]
        legend = f" ({', '.join(named)})" if named else ""
        raise ValueError(f"{path}: {key!r} must have shape {expected}{legend}, got {array.shape}")
    bad = ~np.isfinite(array)
    if bad.any():
        where = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(
            f"{path}: {key!r} has {int(bad.sum())} NaN or infinite values (first at index {where})"
        )
    return array


def _check_frames(path: Path, num_frames: int) -> int:
    if num_frames < 2:
        raise ValueError(f"{path}: a motion needs at least 2 frames, got {num_frames}")
    return int(num_frames)


def _string(path: Path, data, key: str) -> str:
    try:
        value = data[key]
    except Exception as exc:
        raise ValueError(f"{path}: cannot read {key!r}: {exc}") from None
    value = value.item() if isinstance(value, np.ndarray) and value.shape == () else value
    if isinstance(value, bytes):
        value = value.decode("utf-8", "replace")
    if not isinstance(value, str):
        raise ValueError(f"{path}: {key!r} must be a string, got {value!r}")
    return value


def _framerate(path: Path, data) -> float:
    """From mocap_frame_rate / framerate / mocap_framerate when present, else 30."""
    for key in FRAMERATE_KEYS:
        if key in data.files:
            rate = float(_array(path, data, key, ()))
            if rate <= 0.0:
                raise ValueError(f"{path}: {key!r} must be > 0, got {rate}")
            return rate
    return DEFAULT_FRAMERATE


def _betas_argument(path: Path, betas: Any) -> np.ndarray:
    try:
        array = np.asarray(betas, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"{path}: betas must be a list of numbers, got {betas!r}") from None
    if not np.isfinite(array).all():
        raise ValueError(f"{path}: betas must be finite, got {array}")
    return array
