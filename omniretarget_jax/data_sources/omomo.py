"""OMOMO human-object sequences (Li et al., "Object Motion Guided Human Motion Synthesis").

The file is a joblib (or plain) pickle holding a list, or a dict keyed by index, of sequence
dicts. Per sequence, T frames at 30 frames/s in a +Z-up world:

    seq_name     str          "sub16_clothesstand_000": subject, object name, take
    gender       str          "male", "female" or "neutral"
    betas        (16,)/(1, N) SMPL-X shape
    trans        (T, 3)       SMPL-X translation (world pelvis = J0(betas) + trans)
    root_orient  (T, 3)       pelvis axis-angle
    pose_body    (T, 63)      21 body joints, axis-angle
    trans2joint  (3,)         the dataset's canonicalisation offset (kept in metadata)
    obj_rot      (T, 3, 3)    object rotation R_t
    obj_trans    (T, 3)/(T, 3, 1)  object translation p_t
    obj_scale    (T,)/(T, 1)  object scale c_t
    obj_com_pos  (T, 3)       object centre of mass (optional; kept in metadata)

A vertex v of the object mesh lies at c_t R_t v + p_t. The mesh is
<object_directory>/<object>_cleaned_simplified.obj (OMOMO's captured_objects layout), else
<object>.obj, the object name being the second "_" field of seq_name.

Body joints come from the project's SMPL-X forward kinematics (body/skeleton.py) with the
user's licensed model from model_directory; gender "auto" (default) takes the file's gender
when that model is there, else neutral. The clip gets the 22 body joints, the object's
ObjectTrack and object_points: object_sample_points seeded surface samples of the mesh, posed
per frame.

Pickles can run code when read: load only files from a source you trust.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..body.names import SMPLX_BODY_JOINTS
from ..body.smplx_model import GENDERS, fit_length, load_smplx_model, rest_height
from ..motion import MotionData
from ..scene.objects import ObjectTrack, load_object_mesh, sample_object_points
from .base import DataSource
from .smplx import model_gender
from .registry import register

OMOMO_FRAMERATE = 30.0
REQUIRED_KEYS = ("seq_name", "gender", "betas", "trans", "root_orient", "pose_body", "obj_rot", "obj_trans", "obj_scale")
MESH_NAMES = ("{}_cleaned_simplified.obj", "{}.obj")
NUM_BODY = len(SMPLX_BODY_JOINTS)


@register("omomo")
class OmomoDataSource(DataSource):
    """One sequence of an OMOMO pickle (see the module docstring).

    model_directory: folder with SMPLX_<GENDER>.npz/.pkl (required). object_directory: folder
    of the object meshes (default: <motion file's folder>/captured_objects). sequence: the
    sequence's seq_name or its index in the file (required when the file holds several).
    gender: "auto", "neutral", "male" or "female". object_sample_points: object points per
    frame. framerate: the file's rate (OMOMO: 30).
    """

    def __init__(
        self,
        motion_file: str | Path,
        model_directory: str | Path | None = None,
        object_directory: str | Path | None = None,
        sequence: str | int | None = None,
        gender: str = "auto",
        object_sample_points: int = 50,
        framerate: float = OMOMO_FRAMERATE,
    ) -> None:
        self.motion_file = Path(motion_file)
        self.model_directory = None if model_directory is None else Path(model_directory)
        self.object_directory = (
            self.motion_file.parent / "captured_objects" if object_directory is None else Path(object_directory)
        )
        if sequence is not None and (isinstance(sequence, bool) or not isinstance(sequence, (str, int))):
            raise ValueError(f"{self.motion_file}: sequence must be a seq_name or an index, got {sequence!r}")
        self.sequence = sequence
        self.gender = str(gender).lower()
        if self.gender not in GENDERS + ("auto",):
            raise ValueError(f"{self.motion_file}: unknown gender {gender!r}; expected one of {list(GENDERS) + ['auto']}")
        if isinstance(object_sample_points, bool) or not isinstance(object_sample_points, int) or object_sample_points < 1:
            raise ValueError(f"{self.motion_file}: object_sample_points must be an integer >= 1, got {object_sample_points!r}")
        self.object_sample_points = object_sample_points
        self.framerate = framerate

    def load(self) -> MotionData:
        """The chosen sequence: body joints (T, 22, 3), the object's track and points."""
        path = self.motion_file
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such OMOMO file")
        if self.model_directory is None:
            raise ValueError(
                f"{path}: OMOMO sequences hold SMPL-X parameters; pass model_directory=<folder with"
                " SMPLX_NEUTRAL.npz (and SMPLX_MALE.npz, SMPLX_FEMALE.npz)> (https://smpl-x.is.tue.mpg.de)"
            )
        sequence = self._select(read_sequences(path))
        name = sequence["seq_name"]
        where = f"{path}: sequence {name!r}"
        trans = _array(where, sequence, "trans", (None, 3))
        num_frames = trans.shape[0]
        if num_frames < 2:
            raise ValueError(f"{where}: a motion needs at least 2 frames, got {num_frames}")
        root_orient = _array(where, sequence, "root_orient", (num_frames, 3))
        pose_body = _array(where, sequence, "pose_body", (num_frames, 63))
        betas = _array(where, sequence, "betas", None).reshape(-1)
        obj_rot = _array(where, sequence, "obj_rot", (num_frames, 3, 3))
        obj_trans = _array(where, sequence, "obj_trans", (num_frames, 3, 1), (num_frames, 3)).reshape(num_frames, 3)
        obj_scale = _array(where, sequence, "obj_scale", (num_frames, 1), (num_frames,)).reshape(num_frames)
        extras = {}
        if "trans2joint" in sequence:
            extras["trans2joint"] = _array(where, sequence, "trans2joint", (3,), (1, 3)).reshape(3)
        if "obj_com_pos" in sequence:
            extras["obj_com_pos"] = _array(where, sequence, "obj_com_pos", (num_frames, 3))
        gender = sequence["gender"]
        if isinstance(gender, bytes):
            gender = gender.decode("utf-8", "replace")
        if not isinstance(gender, str):
            raise ValueError(f"{where}: 'gender' must be a string, got {gender!r}")

        from ..body.skeleton import forward_kinematics, skeleton_from_model  # JAX, imported for these files only

        model = load_smplx_model(self.model_directory, model_gender(self.gender, gender.lower(), self.model_directory))
        betas = fit_length(betas, model.num_betas)
        pose = np.zeros((num_frames, 55, 3))
        pose[:, 0] = root_orient
        pose[:, 1 : 1 + 21] = pose_body.reshape(num_frames, 21, 3)
        joints, quats = forward_kinematics(skeleton_from_model(model), pose, betas, trans)
        joints = np.asarray(joints, dtype=np.float64)[:, :NUM_BODY]
        quats = np.asarray(quats, dtype=np.float64)[:, :NUM_BODY]

        object_name = _object_name(where, name)
        mesh_path = self._mesh_path(where, object_name)
        track = ObjectTrack(
            name=object_name,
            mesh=load_object_mesh(mesh_path),
            rotations=obj_rot,
            translations=obj_trans,
            scales=obj_scale,
            source=where,
        )
        points = track.to_world(sample_object_points(track.mesh, self.object_sample_points, seed=0))
        return MotionData(
            positions=joints,
            target_names=SMPLX_BODY_JOINTS,
            framerate=self.framerate,
            root_orientations=quats[:, 0],
            root_translations=joints[:, 0],
            human_height=rest_height(model, betas),
            metadata={
                "format": "omomo",
                "seq_name": name,
                "object_name": object_name,
                "object_mesh": str(mesh_path),
                "joint_orientations": quats,
                "trans": trans,
                "betas": betas,
                "gender": model.gender,
                "file_gender": gender,
                "model_path": str(model.path),
                **extras,
            },
            source_path=str(path),
            object_points=points,
            object_track=track,
        )

    def _select(self, sequences: list[dict]) -> dict:
        """The sequence named or indexed by self.sequence (the only one when None)."""
        path = self.motion_file
        names = [s["seq_name"] for s in sequences]
        if self.sequence is None:
            if len(sequences) > 1:
                shown = ", ".join(repr(n) for n in names[:5]) + (", ..." if len(names) > 5 else "")
                raise ValueError(
                    f"{path}: the file holds {len(sequences)} sequences ({shown}); choose one with"
                    " the option sequence=<seq_name or index>"
                )
            return sequences[0]
        if isinstance(self.sequence, int):
            if not 0 <= self.sequence < len(sequences):
                raise ValueError(f"{path}: sequence index {self.sequence} out of range; the file holds {len(sequences)}")
            return sequences[self.sequence]
        if self.sequence not in names:
            raise ValueError(f"{path}: no sequence named {self.sequence!r} among its {len(names)}, e.g. {names[:5]}")
        return sequences[names.index(self.sequence)]

    def _mesh_path(self, where: str, object_name: str) -> Path:
        candidates = [self.object_directory / pattern.format(object_name) for pattern in MESH_NAMES]
        for candidate in candidates:
            if candidate.is_file():
                return candidate
        raise FileNotFoundError(f"{where}: no mesh for object {object_name!r}; looked for {', '.join(map(str, candidates))}")



def read_sequences(path: Path) -> list[dict]:
    """The sequence dicts of an OMOMO file (a list, or a dict keyed by index, of dicts), each
    checked for the REQUIRED_KEYS and a string seq_name; ValueError naming the file."""
    import joblib  # here, not at the top: 0.1 s of every process's import otherwise

    try:  # joblib reads its own dumps (arrays stored beside the pickle) and plain pickles
        data = joblib.load(path)
    except Exception as error:  # UnpicklingError, EOFError, ValueError, ...
        raise ValueError(f"{path}: cannot read as a joblib/pickle file: {type(error).__name__}: {error}") from None
    if isinstance(data, dict):
        data = [data] if "seq_name" in data else list(data.values())
    if not isinstance(data, (list, tuple)) or not data:
        raise ValueError(f"{path}: expected a non-empty list (or dict) of OMOMO sequence dicts, got {type(data).__name__}")
    for index, sequence in enumerate(data):
        if not isinstance(sequence, dict):
            raise ValueError(f"{path}: sequence {index} is a {type(sequence).__name__}, not a dict")
        missing = [key for key in REQUIRED_KEYS if key not in sequence]
        if missing:
            raise ValueError(f"{path}: sequence {index} lacks the keys {missing}; keys present: {sorted(sequence)}")
        if not isinstance(sequence["seq_name"], str):
            raise ValueError(f"{path}: sequence {index}: 'seq_name' must be a string, got {sequence['seq_name']!r}")
    return list(data)


def _object_name(where: str, seq_name: str) -> str:
    parts = seq_name.split("_")
    if len(parts) < 2 or not parts[1]:
        raise ValueError(f"{where}: cannot tell the object from seq_name (expected <subject>_<object>_<take>)")
    return parts[1]


def _array(where: str, sequence: dict, key: str, *shapes: tuple | None) -> np.ndarray:
    """sequence[key] as finite float64 of one of shapes (None entries: any size; shape None:
    any); errors name the sequence and key."""
    try:
        array = np.asarray(sequence[key], dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: {key!r} is not numeric: {type(sequence[key]).__name__}") from None

    def fits(shape: tuple | None) -> bool:
        if shape is None:
            return True
        return array.ndim == len(shape) and all(w is None or g == w for g, w in zip(array.shape, shape))

    if not any(fits(shape) for shape in shapes):
        expected = " or ".join("(" + ", ".join("N" if s is None else str(s) for s in shape) + ")" for shape in shapes)
        raise ValueError(f"{where}: {key!r} must have shape {expected}, got {array.shape}")
    bad = ~np.isfinite(array)
    if bad.any():
        index = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"{where}: {key!r} has {int(bad.sum())} NaN or infinite values (first at index {index})")
    return array
