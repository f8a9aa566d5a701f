# Source configuration for SMPL-X motion (omniretarget-jax retarget --source-config FILE.yaml).
# Relative paths resolve against this file's folder.
type: smplx
# A (T, J, 3) .npy of joint positions, a .npz with global_joint_positions, or an AMASS
# stage-ii .npz (the latter needs model_directory).
motion: path/to/motion_stageii.npz
# Folder with SMPLX_NEUTRAL/MALE/FEMALE .npz or .pkl (your own licensed copy).
model_directory: path/to/smplx/models
# neutral, male, female, or auto (the file's gender when that model is present).
gender: neutral
# Shape coefficients replacing the file's, e.g. [0.2, -0.1, 0.0]; null keeps the file's.
betas: null
# Optional: robot-profile source entry for the joint mapping (default: the entry of this type).
source: smplx
# Optional: the clip's frame rate, overriding the file's.
framerate: null
# Optional: terrain mesh (.obj, .stl, .ply, .gltf, .glb; flat ground when null).
terrain: null
