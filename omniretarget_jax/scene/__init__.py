"""The scene: terrain meshes, their signed-distance grids and interaction-mesh samples, and
moving objects."""

from omniretarget_jax.scene.objects import ObjectTrack, load_object_mesh, sample_object_points

from omniretarget_jax.scene.samples import terrain_samples, terrain_samples_per_frame
from omniretarget_jax.scene.sdf import (
    SdfGrid,
    build_sdf_grid,
    flat_ground_lookup,
    mesh_signed_distance,
    region_of_interest,
    scaled_grid,
    scaled_sdf_lookup,
    sdf_lookup,
)
from omniretarget_jax.scene.terrain import (
    TERRAIN_SUFFIXES,
    Terrain,
    load_terrain,
    scale_terrain,
    terrain_distance,
    terrain_grid,
    terrain_support,
    write_terrain,
)

__all__ = [
    "ObjectTrack",
    "SdfGrid",
    "TERRAIN_SUFFIXES",
    "Terrain",
    "build_sdf_grid",
    "flat_ground_lookup",
    "load_object_mesh",
    "load_terrain",
    "mesh_signed_distance",
    "region_of_interest",
    "sample_object_points",
    "scale_terrain",
    "scaled_grid",
    "scaled_sdf_lookup",
    "sdf_lookup",
    "terrain_distance",
    "terrain_grid",
    "terrain_samples",
    "terrain_samples_per_frame",
    "terrain_support",
    "write_terrain",
]
