# Source configuration for named world joint positions (omniretarget-jax retarget --source-config FILE.yaml).
# Relative paths resolve against this file's folder.
type: joint_positions
# A (T, J, 3) .npy plus names (joint_names or names_file, else <stem>.json or meta.json beside
# it), or a .npz holding positions and joint_names.
motion: path/to/joints_120fps.npy
# The names, in column order: a list here, or a names file (JSON list, JSON object with
# "joint_names", or one name per line).
joint_names: null
names_file: null
# Length unit of the file: m, cm or mm (null: the file's, else m).
units: null
# Up axis of the file: y or z (null: the file's, else z). +Y up becomes +Z up by (x, y, z) -> (z, x, y).
up_axis: null
# Robot-profile source entry for the joint mapping (the G1 "mocap" entry fits
# Hips/LeftUpLeg/.../RightHand skeletons).
source: mocap
# Optional: the clip's frame rate, overriding the file's.
framerate: null
# Optional: terrain mesh (.obj, .stl, .ply, .gltf, .glb; flat ground when null).
terrain: null
