"""A synthetic SMPL-X model file for tests: the real key layout and shapes, known rest joints.

The real SMPL-X model is licensed and never shipped. This file has the same keys and array
shapes (v_template (10475, 3), f (20908, 3), shapedirs (10475, 3, 20 or 400), posedirs
(10475, 3, 486), J_regressor (55, 10475), kintree_table (2, 55), weights (10475, 55), hand PCA
components and means, face landmark tables) but made-up values:

- each joint's J_regressor row averages 8 vertices placed on a small cube around the joint, so
  the rest joints are exactly REST_JOINTS (a ~1.73 m human in the +Y-up body frame, T-pose,
  +X to the subject's left, +Z forward);
- the other vertices lie along the bones, between the sole (y = SOLE_Y) and the top of the head
  (y = HEAD_TOP_Y), so the rest mesh height is REST_HEIGHT;
- shapedirs[..., 0] = 0.1 * v_template: betas[0] = b scales the body by 1 + 0.1 b about the
  origin; the other components (and the expression ones) are small seeded noise.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import scipy.sparse

from omniretarget_jax.body.names import SMPLX_BODY_PARENTS

NUM_VERTICES = 10475
NUM_FACES = 20908
NUM_JOINTS = 55
ROOT_SENTINEL = 4294967295  # kintree_table[0, 0] in the real files (uint32 -1)
GROUP_SIZE = 8  # vertices averaged by each J_regressor row

# The SMPL-X kinematic tree (55,): 22 body joints, jaw and eyes under the head (15), each hand's
# index, middle, pinky, ring and thumb chains of 3 under its wrist (20 left, 21 right).
_HAND_CHAINS = 5


def _smplx_parents() -> np.ndarray:
    parents = list(SMPLX_BODY_PARENTS) + [15, 15, 15]
    for wrist, first in ((20, 25), (21, 40)):
        for finger in range(_HAND_CHAINS):
            base = first + 3 * finger
            parents += [wrist, base, base + 1]
    return np.array(parents, dtype=np.int64)


SMPLX_PARENTS = _smplx_parents()

# Bone offsets child - parent (metres) of the left side and centre; the right side mirrors x.
_BODY_OFFSETS = {
    1: (0.06, -0.09, -0.01),  # L_Hip
    3: (0.0, 0.11, -0.02),  # Spine1
    4: (0.04, -0.38, 0.0),  # L_Knee
    6: (0.0, 0.13, 0.0),  # Spine2
    7: (-0.01, -0.40, -0.04),  # L_Ankle
    9: (0.0, 0.05, 0.02),  # Spine3
    10: (0.02, -0.06, 0.12),  # L_Foot
    12: (0.0, 0.21, -0.03),  # Neck
    13: (0.07, 0.11, -0.01),  # L_Collar
    15: (0.0, 0.09, 0.05),  # Head
    16: (0.11, 0.03, -0.01),  # L_Shoulder
    18: (0.26, 0.0, 0.0),  # L_Elbow (T-pose: arms along +-x)
    20: (0.25, 0.0, 0.0),  # L_Wrist
    22: (0.0, -0.03, 0.03),  # Jaw
    23: (0.03, 0.06, 0.08),  # L_Eye
}
_RIGHT_OF = {2: 1, 5: 4, 8: 7, 11: 10, 14: 13, 17: 16, 19: 18, 21: 20, 24: 23}
# Left hand, per finger: offsets of joints 1, 2, 3 (from the wrist, then along the finger).
_FINGER_OFFSETS = (
    ((0.09, 0.0, 0.03), (0.03, 0.0, 0.0), (0.025, 0.0, 0.0)),  # index
    ((0.095, 0.0, 0.01), (0.035, 0.0, 0.0), (0.025, 0.0, 0.0)),  # middle
    ((0.08, -0.01, -0.04), (0.025, 0.0, 0.0), (0.02, 0.0, 0.0)),  # pinky
    ((0.09, -0.005, -0.02), (0.03, 0.0, 0.0), (0.025, 0.0, 0.0)),  # ring
    ((0.03, -0.01, 0.03), (0.03, -0.005, 0.02), (0.025, 0.0, 0.015)),  # thumb
)
PELVIS = (0.003, -0.35, 0.012)


def _rest_joints() -> np.ndarray:
    offsets = np.zeros((NUM_JOINTS, 3))
    for joint, offset in _BODY_OFFSETS.items():
        offsets[joint] = offset
    for right, left in _RIGHT_OF.items():
        offsets[right] = offsets[left] * (-1.0, 1.0, 1.0)
    for finger, chain in enumerate(_FINGER_OFFSETS):
        for k, offset in enumerate(chain):
            offsets[25 + 3 * finger + k] = offset
            offsets[40 + 3 * finger + k] = np.array(offset) * (-1.0, 1.0, 1.0)
    joints = np.zeros((NUM_JOINTS, 3))
    joints[0] = PELVIS
    for joint in range(1, NUM_JOINTS):
        joints[joint] = joints[SMPLX_PARENTS[joint]] + offsets[joint]
    return joints


REST_JOINTS = _rest_joints()  # (55, 3) body frame, +Y up
HEAD_TOP_Y = float(REST_JOINTS[15, 1] + 0.19)
SOLE_Y = float(min(REST_JOINTS[7, 1], REST_JOINTS[8, 1]) - 0.08)
REST_HEIGHT = HEAD_TOP_Y - SOLE_Y
HEIGHT_SCALE_PER_BETA0 = 0.1


def synthetic_rest_joints() -> np.ndarray:
    """The synthetic model's rest joints (55, 3) at zero betas, body frame (+Y up)."""
    return REST_JOINTS.copy()


def synthetic_model_arrays(
    num_betas: int = 10, sparse_regressor: bool = False, seed: int = 0
) -> dict:
    """The model's arrays by key, as written by write_synthetic_smplx_model."""
    if num_betas not in (10, 300):
        raise ValueError(f"num_betas must be 10 or 300, got {num_betas}")
    num_expression = 10 if num_betas == 10 else 100
    rng = np.random.default_rng(seed)

    # Joint groups: vertices [8 j, 8 j + 8) on a 1 cm cube around joint j (mean: the joint).
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * 0.01
    grouped = NUM_JOINTS * GROUP_SIZE
    vertices = np.zeros((NUM_VERTICES, 3))
    vertices[:grouped] = (REST_JOINTS[:, None, :] + corners[None]).reshape(-1, 3)
    owner = np.zeros(NUM_VERTICES, dtype=np.int64)
    owner[:grouped] = np.repeat(np.arange(NUM_JOINTS), GROUP_SIZE)

    # Extremes: the top of the head and the soles, then the rest along the bones.
    vertices[grouped] = (REST_JOINTS[15, 0], HEAD_TOP_Y, REST_JOINTS[15, 2])
    owner[grouped] = 15
    for k, ankle in enumerate((7, 8)):
        vertices[grouped + 1 + k] = (REST_JOINTS[ankle, 0], SOLE_Y, REST_JOINTS[ankle, 2] + 0.05)
        owner[grouped + 1 + k] = ankle
    first_free = grouped + 3
    count = NUM_VERTICES - first_free
    child = 1 + np.arange(count) % (NUM_JOINTS - 1)
    along = rng.uniform(0.0, 1.0, count)[:, None]
    start, end = REST_JOINTS[SMPLX_PARENTS[child]], REST_JOINTS[child]
    points = start + along * (end - start) + rng.normal(0.0, 0.02, (count, 3))
    points[:, 1] = np.clip(points[:, 1], SOLE_Y + 1e-3, HEAD_TOP_Y - 1e-3)
    vertices[first_free:] = points
    owner[first_free:] = child

    regressor = np.zeros((NUM_JOINTS, NUM_VERTICES))
    regressor[owner[:grouped], np.arange(grouped)] = 1.0 / GROUP_SIZE

    shapedirs = np.zeros((NUM_VERTICES, 3, num_betas + num_expression))
    shapedirs[:, :, 0] = HEIGHT_SCALE_PER_BETA0 * vertices
    shapedirs[:, :, 1:] = rng.normal(0.0, 0.003, (NUM_VERTICES, 3, num_betas + num_expression - 1))

    weights = np.zeros((NUM_VERTICES, NUM_JOINTS))
    weights[np.arange(NUM_VERTICES), owner] = 1.0
    kintree = np.stack([SMPLX_PARENTS, np.arange(NUM_JOINTS)]).astype(np.int64)
    kintree[0, 0] = ROOT_SENTINEL
    faces = rng.integers(0, NUM_VERTICES, (NUM_FACES, 3)).astype(np.int32)

    def hand_components() -> np.ndarray:
        q, _ = np.linalg.qr(rng.normal(size=(45, 45)))
        return q

    def barycentric(shape: tuple) -> np.ndarray:
        w = rng.uniform(0.1, 1.0, shape + (3,))
        return w / w.sum(axis=-1, keepdims=True)

    return {
        "v_template": vertices,
        "f": faces,
        "shapedirs": shapedirs,
        "posedirs": np.zeros((NUM_VERTICES, 3, 486), dtype=np.float32),
        "J_regressor": scipy.sparse.csc_matrix(regressor) if sparse_regressor else regressor,
        "kintree_table": kintree,
        "weights": weights,
        "hands_componentsl": hand_components(),
        "hands_componentsr": hand_components(),
        "hands_meanl": rng.normal(0.0, 0.1, 45),
        "hands_meanr": rng.normal(0.0, 0.1, 45),
        "lmk_faces_idx": rng.integers(0, NUM_FACES, 51).astype(np.int64),
        "lmk_bary_coords": barycentric((51,)),
        "dynamic_lmk_faces_idx": rng.integers(0, NUM_FACES, (79, 17)).astype(np.int64),
        "dynamic_lmk_bary_coords": barycentric((79, 17)),
    }


def write_synthetic_smplx_model(
    directory: str | Path,
    gender: str = "NEUTRAL",
    num_betas: int = 10,
    sparse_regressor: bool = False,
    file_format: str = "npz",
    seed: int = 0,
) -> Path:
    """Write directory/SMPLX_<GENDER>.npz (or .pkl) and return its path.

    num_betas: 10 (shapedirs (..., 20) = 10 shape + 10 expression) or 300 ((..., 400) = 300 +
    100). sparse_regressor: J_regressor as a scipy sparse matrix (a 0-d object entry in .npz, as
    np.savez stores it; the real .pkl files hold it that way). Deterministic for a seed.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    arrays = synthetic_model_arrays(num_betas, sparse_regressor, seed)
    path = directory / f"SMPLX_{gender.upper()}.{file_format}"
    if file_format == "npz":
        np.savez(path, **arrays)
    elif file_format == "pkl":
        with open(path, "wb") as f:
            pickle.dump(arrays, f, protocol=2)
    else:
        raise ValueError(f"file_format must be 'npz' or 'pkl', got {file_format!r}")
    return path
