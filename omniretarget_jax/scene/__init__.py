"""The scene: terrain meshes, their signed-distance grids and interaction-mesh samples, and
moving objects."""

from omniretarget_jax.scene.objects import ObjectTrack, load_object_mesh, sample_object_points

from omniretarget_jax.scene.samples import terrain_samples, terrain_samples_per_frame
from omniretarget_jax.scene.sdf import (
    SdfGrid,
    build_sdf_grid,
    mesh_signed_distance,
    region_of_interest,
    scaled_grid,
    scaled_sdf_lookup,
    sdf_lookup,
)
from omniretarget_jax.scene.terrain import (
    TERRAIN_SUFFIXES,
    Terrain,
    grid_lookup,
    load_terrain,
    terrain_grid,
    write_terrain,
)

__all__ = [
    "ObjectTrack",
    "SdfGrid",
    "TERRAIN_SUFFIXES",
    "Terrain",
    "build_sdf_grid",
    "grid_lookup",
    "load_object_mesh",
    "load_terrain",
    "mesh_signed_distance",
    "region_of_interest",
    "sample_object_points",
    "scaled_grid",
    "scaled_sdf_lookup",
    "sdf_lookup",
    "terrain_grid",
    "terrain_samples",
    "terrain_samples_per_frame",
    "write_terrain",
]
