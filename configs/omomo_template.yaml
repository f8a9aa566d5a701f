# Source configuration for an OMOMO human-object sequence (omniretarget-jax retarget
# --source-config FILE.yaml [--scaled-objects DIR]). Relative paths resolve against this file's folder.
type: omomo
# The dataset's joblib pickle of sequence dicts, e.g. train_diffusion_manip_seq_joints24.p.
motion: path/to/omomo/data/train_diffusion_manip_seq_joints24.p
# Which sequence: its seq_name or its index in the file (needed when the file holds several).
sequence: sub16_clothesstand_000
# Folder with SMPLX_NEUTRAL/MALE/FEMALE .npz or .pkl (your own licensed copy).
model_directory: path/to/smplx/models
# Folder of the object meshes, <object>_cleaned_simplified.obj (default: captured_objects beside
# the motion file).
object_directory: path/to/omomo/data/captured_objects
# auto (the file's gender when that model is present, else neutral), neutral, male or female.
gender: auto
# Object surface samples per frame, added to the interaction mesh as scene points.
object_sample_points: 50
# Optional: robot-profile source entry for the joint mapping (default: the entry of this type,
# else the profile's SMPL-X mapping).
source: null
# Optional: the clip's frame rate, overriding the file's (OMOMO: 30).
framerate: null
# Optional: terrain mesh (flat ground when null).
terrain: null
