# Source configuration for Acclaim ASF/AMC motion capture, the format of the CMU database
# (omniretarget-jax retarget --source-config FILE.yaml). Relative paths resolve against this
# file's folder.
type: asf
motion: path/to/07_01.amc
# The ASF skeleton (default: <motion stem>.asf beside the AMC file, else CMU's <subject>.asf,
# e.g. 07.asf for 07_01.amc).
asf_file: null
# Unit of ASF lengths divided by ":units length": in (CMU, inches), m, cm or mm.
units: in
# Up axis of the file: y (ASF/AMC and CMU) or z. +Y up becomes +Z up by (x, y, z) -> (z, x, y).
up_axis: y
# Frames per second (AMC files carry none; the CMU database is 120).
framerate: 120
# Robot-profile source entry for the joint mapping (default: the entry of type asf; the G1
# "cmu" entry fits CMU's root/lhipjoint/lfemur/.../rradius bone names).
source: cmu
# Optional: terrain mesh (.obj, .stl, .ply, .gltf, .glb; flat ground when null).
terrain: null
