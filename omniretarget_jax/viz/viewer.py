"""Interactive browser viewer of a retargeted clip (viser): a timeline slider and play button,
the robot posed per frame, the ground or terrain, the scaled source keypoints and the
interaction mesh of the current frame.

Scene tree:

    /ground                          grid at z = 0
    /terrain                         the terrain mesh, on a terrain clip
    /robot/<body>                    one frame per robot body, posed by MuJoCo forward
    /robot/<body>/geom_<g>             kinematics (robot.bodies.body_poses); its visible geoms
                                       (groups 0-2) as meshes in the body frame
    /source/keypoints                the source keypoints of the frame (J points)
    /interaction_mesh                the frame's interaction mesh as the solver used it: the
                                       edges of the Delaunay tetrahedralisation of its topology
                                       frame's vertices (the K mapped source targets, then the
                                       ground grid under them or the terrain samples, then the
                                       object points; mesh.mesh_vertices)

The server runs in threads of this process until stop(); run() blocks and plays the clip.
"""

from __future__ import annotations

import time

import mujoco
import numpy as np
import trimesh

from .. import mesh
from ..robot.bodies import body_poses
from ..robot.model import body_names

VISIBLE_GROUPS = (0, 1, 2)  # the geom groups MuJoCo's viewer shows by default
KEYPOINT_COLOUR = (255, 115, 25)
MESH_COLOUR = (60, 160, 255)


def geom_trimesh(model: mujoco.MjModel, geom: int) -> trimesh.Trimesh | None:
    """The surface of one geom in its own frame (None for planes, height fields and other
    kinds without a closed shape here)."""
    kind, size = model.geom_type[geom], model.geom_size[geom]
    if kind == mujoco.mjtGeom.mjGEOM_MESH:
        mesh_id = model.geom_dataid[geom]
        start, count = model.mesh_vertadr[mesh_id], model.mesh_vertnum[mesh_id]
        face_start, face_count = model.mesh_faceadr[mesh_id], model.mesh_facenum[mesh_id]
        return trimesh.Trimesh(
            model.mesh_vert[start : start + count], model.mesh_face[face_start : face_start + face_count], process=False
        )
    if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
        return trimesh.creation.icosphere(subdivisions=2, radius=size[0])
    if kind == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
        sphere = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
        return trimesh.Trimesh(sphere.vertices * size, sphere.faces, process=False)
    if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
        return trimesh.creation.capsule(height=2 * size[1], radius=size[0], count=[12, 12])
    if kind == mujoco.mjtGeom.mjGEOM_CYLINDER:
        return trimesh.creation.cylinder(radius=size[0], height=2 * size[1], sections=16)
    if kind == mujoco.mjtGeom.mjGEOM_BOX:
        return trimesh.creation.box(extents=2 * size)
    return None


def geom_colour(model: mujoco.MjModel, geom: int) -> tuple[int, int, int]:
    """RGB 0-255 of a geom: its material's colour when it has one, else its own rgba."""
    material = model.geom_matid[geom]
    rgba = model.mat_rgba[material] if material >= 0 else model.geom_rgba[geom]
    return tuple(int(round(255 * c)) for c in rgba[:3])


def interaction_mesh_segments(
    targets: np.ndarray,
    t: int,
    grid_size: int,
    grid_margin: float,
    topology_interval: int = 1,
    scene_points: np.ndarray | None = None,
    object_points: np.ndarray | None = None,
) -> np.ndarray:
    """Segments (E, 2, 3) of frame t's interaction mesh as the solver uses it: the unique edges
    of the Delaunay tetrahedralisation of the vertices of frame t's topology frame (the middle
    frame of its block of topology_interval frames, mesh.topology_frames), between frame t's
    vertices. A frame's vertices (mesh.mesh_vertices):
    targets (T, K, 3), then scene_points (T, S, 3) (terrain samples; None: the grid_size x
    grid_size ground grid at z = 0 under the targets, grown by grid_margin), then
    object_points (T, N, 3) when given."""

    def frame_vertices(i: int) -> np.ndarray:
        def pick(points):
            return None if points is None else np.asarray(points, dtype=np.float64)[i : i + 1]

        return mesh.mesh_vertices(pick(targets), grid_size, grid_margin, 1, pick(scene_points), pick(object_points))[0]

    topology_frame = mesh.topology_frames(len(targets), int(topology_interval))[t // int(topology_interval)]
    edges = np.unique(np.sort(mesh.delaunay_edges(frame_vertices(topology_frame)), axis=1), axis=0)
    return frame_vertices(t)[edges]


class MotionViewer:
    """A viser server showing qpos (T, nq) of model at framerate.

    source_points: (T, J, 3) source keypoints to draw, or None; mesh_targets: (T, K, 3) the
    mapped source targets whose interaction mesh to draw, or None; grid_size, grid_margin,
    topology_interval: the solver's (PreparationSettings.ground_grid_size, ground_grid_margin,
    topology_interval); scene_points (T, S, 3): the terrain samples the solver meshed (None: the
    ground grid); object_points (T, N, 3): the object's, or None; terrain: None for flat
    ground, else a trimesh.Trimesh in world coordinates, drawn on the ground grid.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        qpos: np.ndarray,
        framerate: float,
        *,
        source_points: np.ndarray | None = None,
        mesh_targets: np.ndarray | None = None,
        grid_size: int = 6,
        grid_margin: float = 0.3,
        topology_interval: int = 1,
        scene_points: np.ndarray | None = None,
        object_points: np.ndarray | None = None,
        terrain=None,
        host: str = "127.0.0.1",
        port: int = 8080,
    ):
        try:
            import viser
        except ImportError as error:
            raise RuntimeError("the viewer needs viser: pip install 'omniretarget-jax[viewer]'") from error
        qpos = np.asarray(qpos, dtype=np.float64)
        checked = ("source_points", source_points), ("mesh_targets", mesh_targets), ("scene_points", scene_points), (
            "object_points", object_points)
        for label, points in checked:
            if points is not None and (np.ndim(points) != 3 or len(points) != len(qpos) or np.shape(points)[2] != 3):
                raise ValueError(f"{label} must have shape ({len(qpos)}, N, 3), got {np.shape(points)}")
        self.framerate = float(framerate)
        self.num_frames = len(qpos)
        self.positions, self.quaternions = body_poses(model, qpos)  # (T, B, 3), (T, B, 4)
        self.source_points = source_points
        self.mesh_targets = mesh_targets
        self.grid_size, self.grid_margin = int(grid_size), float(grid_margin)
        self.topology_interval = int(topology_interval)
        self.scene_points, self.object_points = scene_points, object_points

        self.server = viser.ViserServer(host=host, port=port, label="omniretarget-jax", verbose=False)
        scene = self.server.scene
        scene.add_grid("/ground", width=20.0, height=20.0, cell_size=0.5, plane="xy")
        if terrain is not None:
            scene.add_mesh_simple("/terrain", np.asarray(terrain.vertices), np.asarray(terrain.faces), color=(150, 150, 150))
        names = body_names(model)
        self.bodies = [scene.add_frame(f"/robot/{names[b]}", show_axes=False) for b in range(1, model.nbody)]
        for g in range(model.ngeom):
            body = model.geom_bodyid[g]
            shape = geom_trimesh(model, g) if body > 0 and model.geom_group[g] in VISIBLE_GROUPS else None
            if shape is None:
                continue
            scene.add_mesh_simple(
                f"/robot/{names[body]}/geom_{g}", shape.vertices, shape.faces, color=geom_colour(model, g),
                position=model.geom_pos[g], wxyz=model.geom_quat[g],
            )
        self.keypoints = None
        if source_points is not None:
            self.keypoints = scene.add_point_cloud(
                "/source/keypoints", np.asarray(source_points[0], np.float32), colors=KEYPOINT_COLOUR,
                point_size=0.04, point_shape="circle",
            )
        self.frame = self.server.gui.add_slider("frame", min=0, max=self.num_frames - 1, step=1, initial_value=0)
        self.playing = self.server.gui.add_checkbox("play", initial_value=False)
        self.show_mesh = self.server.gui.add_checkbox("interaction mesh", initial_value=mesh_targets is not None)
        self.frame.on_update(lambda _: self.show(int(self.frame.value)))
        self.show_mesh.on_update(lambda _: self.show(int(self.frame.value)))
        self.show(0)

    @classmethod
    def from_result(cls, retargeter, result, *, terrain=None, host: str = "127.0.0.1", port: int = 8080) -> "MotionViewer":
        """The viewer of a RetargetResult of an OmniRetargeter: its robot, solved qpos, scaled
        source keypoints and mapped targets, and the interaction mesh's settings and scene
        points (terrain samples, object points) of its preparation."""
        return cls(
            retargeter.model,
            result.qpos,
            result.framerate,
            source_points=result.prepared.motion.positions,
            mesh_targets=result.prepared.problem.targets,
            grid_size=retargeter.settings.preparation.ground_grid_size,
            grid_margin=retargeter.settings.preparation.ground_grid_margin,
            topology_interval=retargeter.settings.preparation.topology_interval,
            scene_points=result.prepared.scene_points,
            object_points=result.prepared.motion.object_points,
            terrain=terrain,
            host=host,
            port=port,
        )

    @property
    def url(self) -> str:
        return f"http://{self.server.get_host()}:{self.server.get_port()}"

    def show(self, t: int) -> None:
        """Pose the scene at frame t (0 <= t < T)."""
        if not 0 <= t < self.num_frames:
            raise ValueError(f"frame {t} is outside the clip's {self.num_frames} frames")
        with self.server.atomic():
            for frame, position, quaternion in zip(self.bodies, self.positions[t], self.quaternions[t]):
                frame.position, frame.wxyz = position, quaternion
            if self.keypoints is not None:
                self.keypoints.points = np.asarray(self.source_points[t], np.float32)
            if self.mesh_targets is not None and self.show_mesh.value:
                segments = interaction_mesh_segments(
                    self.mesh_targets, t, self.grid_size, self.grid_margin, self.topology_interval,
                    self.scene_points, self.object_points,
                )
                self.server.scene.add_line_segments("/interaction_mesh", segments, colors=MESH_COLOUR, thickness=0.004)
            elif self.server.scene.get_handle_by_name("/interaction_mesh") is not None:
                self.server.scene.remove_by_name("/interaction_mesh")

    def run(self) -> None:
        """Block until interrupted (KeyboardInterrupt), advancing the frame at the clip's rate
        while "play" is ticked. The server keeps running afterwards: stop() ends it."""
        while True:
            if self.playing.value:
                self.frame.value = (int(self.frame.value) + 1) % self.num_frames
            time.sleep(1.0 / self.framerate)

    def stop(self) -> None:
        """Stop the server (its threads and port)."""
        self.server.stop()
