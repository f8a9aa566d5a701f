"""Synthetic OMOMO files for tests: the dataset's sequence-dict layout, a box carried by a
procedural SMPL-X motion of the synthetic body model (tests/smplx_synthetic.py).

The body stands upright (root_orient = +90 degrees about x: the SMPL-X body frame's +Y up is the
world's +Z), both arms point forward (shoulders turned 90 degrees about the body's y axis) and
walk along the body's forward direction (world -Y) with a small bob. The box is posed between
the wrists, CARRY_GAP from each, rotating with the root. Its mesh is written at half size and
obj_scale is 2, so the box is right only when the scale is applied.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import joblib
import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from omniretarget_jax.body.skeleton import forward_kinematics, skeleton_from_model
from omniretarget_jax.body.smplx_model import load_smplx_model
from smplx_synthetic import write_synthetic_smplx_model

CARRY_GAP = 0.04  # m, each wrist joint outside the box side it holds
BOX_DEPTH, BOX_HEIGHT = 0.3, 0.25
OBJECT_SCALE = 2.0
UPRIGHT = np.array([np.pi / 2, 0.0, 0.0])  # root_orient of an upright body


def carry_sequence(model_directory: Path, num_frames: int = 20, name: str = "sub1_box_000") -> tuple[dict, trimesh.Trimesh]:
    """(an OMOMO sequence dict, the box mesh at half size in its own frame)."""
    t = np.arange(num_frames) / 30.0
    trans = np.stack([np.zeros(num_frames), -0.8 * t, 0.3 + 0.01 * np.sin(6.0 * t)], axis=1)
    root_orient = np.tile(UPRIGHT, (num_frames, 1))
    pose_body = np.zeros((num_frames, 21, 3))
    pose_body[:, 15] = [0.0, -np.pi / 2, 0.0]  # L_Shoulder (joint 16): the arm forward
    pose_body[:, 16] = [0.0, np.pi / 2, 0.0]  # R_Shoulder (17)
    betas = np.zeros((1, 16))

    model = load_smplx_model(model_directory, "neutral")
    pose = np.zeros((num_frames, 55, 3))
    pose[:, 0], pose[:, 1:22] = root_orient, pose_body
    joints, _ = forward_kinematics(skeleton_from_model(model), pose, betas[0], trans)
    wrists = np.asarray(joints)[:, [20, 21]]  # (T, 2, 3)
    rotation = Rotation.from_rotvec(UPRIGHT).as_matrix()  # body frame -> world, every frame
    width = float(np.linalg.norm(wrists[0, 0] - wrists[0, 1])) - 2.0 * CARRY_GAP
    extents = np.array([width, BOX_HEIGHT, BOX_DEPTH])  # body frame: x left, y up, z forward
    box = trimesh.creation.box(extents=extents / OBJECT_SCALE)
    centre = wrists.mean(axis=1)
    sequence = {
        "seq_name": name,
        "gender": "male",
        "betas": betas,
        "trans": trans,
        "root_orient": root_orient,
        "pose_body": pose_body.reshape(num_frames, 63),
        "rest_offsets": np.zeros((24, 3)),
        "trans2joint": -np.asarray(joints)[0, 0] + trans[0],
        "obj_scale": np.full(num_frames, OBJECT_SCALE),
        "obj_rot": np.tile(rotation, (num_frames, 1, 1)),
        "obj_trans": centre[:, :, None],  # (T, 3, 1), as the dataset stores it
        "obj_com_pos": centre,
    }
    return sequence, box


def write_omomo(folder: Path, num_frames: int = 20, sequences: int = 1, plain_pickle: bool = False) -> tuple[Path, Path]:
    """Write folder/models/SMPLX_NEUTRAL.npz, folder/captured_objects/box_cleaned_simplified.obj
    and folder/omomo.p (a joblib dump of {index: sequence}, or a plain pickle of a list).
    Returns (the OMOMO file, the model directory)."""
    models = folder / "models"
    write_synthetic_smplx_model(models)
    data = []
    for index in range(sequences):
        sequence, box = carry_sequence(models, num_frames, name=f"sub1_box_{index:03d}")
        data.append(sequence)
    objects = folder / "captured_objects"
    objects.mkdir(parents=True, exist_ok=True)
    box.export(objects / "box_cleaned_simplified.obj")
    path = folder / "omomo.p"
    if plain_pickle:
        with open(path, "wb") as handle:
            pickle.dump(data, handle)
    else:
        joblib.dump(dict(enumerate(data)), path)
    return path, models
