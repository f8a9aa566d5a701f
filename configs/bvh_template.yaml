# Source configuration for BVH motion capture (omniretarget-jax retarget --source-config FILE.yaml).
# Relative paths resolve against this file's folder.
type: bvh
motion: path/to/clip.bvh
# Length unit of the file: cm (Mixamo and most exporters), m or mm.
units: cm
# Up axis of the file: y (the BVH convention) or z. +Y up becomes +Z up by (x, y, z) -> (z, x, y).
up_axis: y
# Remove "prefix:" from joint names (mixamorig:Hips -> Hips).
strip_prefix: true
# Robot-profile source entry for the joint mapping (default: the entry of type bvh; the G1
# "bvh" and "mocap" entries fit Hips/LeftUpLeg/.../RightHand skeletons such as Mixamo's).
source: bvh
# Optional: a skeleton with other joint names maps them here (source target -> robot body),
# over the source entry's mapping: an entry replaces the entry's of the same target and of the
# same body, null removes one. height_estimation and base_orientation keys replace the entry's.
joint_mapping: null
#   hip_centre: pelvis
#   l_knee: left_knee_link
height_estimation: null
#   {head: head, feet: [l_toe_End, r_toe_End]}
base_orientation: null
#   {pelvis: hip_centre, left_hip: l_hip, right_hip: r_hip, spine: chest}
# Optional: the clip's frame rate, overriding 1 / Frame Time.
framerate: null
# Optional: terrain mesh (.obj, .stl, .ply, .gltf, .glb; flat ground when null).
terrain: null
