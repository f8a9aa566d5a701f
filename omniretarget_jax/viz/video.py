"""Offscreen video of a retargeted clip: the robot, the terrain and the source keypoints,
rendered by MuJoCo and encoded to mp4 (H.264) by ffmpeg through imageio-ffmpeg.

The render model is the robot's MjSpec plus static world geoms: a checkered floor plane (at
z = 0, or under the terrain's lowest point), the terrain mesh when there is one, and a sky.
Only world geoms are added, so its qpos layout is the robot's (7 + DOF). Keypoints are drawn per
frame as spheres appended to the MuJoCo scene (mjvScene user geoms).

Camera, at a fixed azimuth and elevation: it sees a box whole from a distance d = margin r /
sin(a / 2) of the box's centre, r the half diagonal and a the smaller of the vertical and
horizontal fields of view (camera_view). On flat ground it follows the robot, looking at the
centre of the box around its geoms in each frame (robot_boxes), at the distance that holds the
largest of them; on a terrain it stays still, holding the robot's boxes of every frame and the
terrain.

Headless OpenGL: MUJOCO_GL selects the backend (egl, osmesa or glfw); unset means egl, which
needs libEGL (on machines without a GPU, Mesa's software renderer works); osmesa needs
libOSMesa.
"""

from __future__ import annotations

import importlib
import os
import warnings
from pathlib import Path
from typing import Iterable, Iterator

import mujoco
import numpy as np

from ..files import write_atomic_file
from ..robot.model import load_robot_spec

KEYPOINT_RGBA = (1.0, 0.45, 0.1, 1.0)
TERRAIN_RGBA = (0.62, 0.58, 0.52, 1.0)
FLOOR_BELOW_TERRAIN = 1e-3  # metres: the floor plane under a terrain's lowest point (no z-fighting)
FRAMING_MARGIN = 1.1


def robot_boxes(model: mujoco.MjModel, qpos: np.ndarray) -> np.ndarray:
    """(T, 2, 3) lower and upper corners, per row of qpos (T, nq), of the box around the
    bounding spheres of the robot's geoms (those of bodies other than the world): centre
    x_g +- rbound_g."""
    data = mujoco.MjData(model)
    robot = model.geom_bodyid > 0
    radius = model.geom_rbound[robot][:, None]
    boxes = np.empty((len(qpos), 2, 3))
    for t, q in enumerate(np.asarray(qpos, dtype=np.float64)):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        centres = data.geom_xpos[robot]
        boxes[t] = (centres - radius).min(axis=0), (centres + radius).max(axis=0)
    return boxes


def camera_view(lower, upper, fovy: float, aspect: float, margin: float = FRAMING_MARGIN) -> tuple[np.ndarray, float]:
    """(lookat (3,), distance) of a camera that sees the box [lower, upper] whole from any
    direction: lookat c = (lower + upper) / 2, distance margin r / sin(a / 2) with r = |upper -
    lower| / 2 and a the smaller of fovy (degrees, vertical) and the horizontal field of view
    2 atan(aspect tan(fovy / 2)), aspect = width / height: the box's bounding sphere lies in the
    cone of half-angle a / 2 about the view direction."""
    lower, upper = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
    half_y = np.deg2rad(fovy) / 2
    half = min(half_y, np.arctan(aspect * np.tan(half_y)))
    radius = max(np.linalg.norm(upper - lower) / 2, 1e-3)
    return (lower + upper) / 2, float(margin * radius / np.sin(half))


def scene_model(robot_path: str | os.PathLike, terrain=None, *, width: int = 640, height: int = 480) -> mujoco.MjModel:
    """The robot model (URDF or MJCF at robot_path, free base added) with a floor (terrain
    None: the plane z = 0; else the trimesh.Trimesh terrain, in world coordinates) and a sky,
    its offscreen buffer width x height pixels."""
    spec = load_robot_spec(robot_path)
    spec.visual.global_.offwidth = max(int(width), spec.visual.global_.offwidth)
    spec.visual.global_.offheight = max(int(height), spec.visual.global_.offheight)
    # Without a GPU (Mesa's software renderer) a frame takes 0.28 s with MuJoCo's defaults
    # (floor reflection, 4096-pixel shadow map, 4x multisampling) and 0.04 s without
    # reflection, with 2048 pixels and no multisampling (640 x 480, G1).
    spec.visual.quality.shadowsize = 2048
    spec.visual.quality.offsamples = 0
    spec.add_texture(
        name="or_sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX, builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
        rgb1=[0.55, 0.7, 0.85], rgb2=[0.1, 0.12, 0.15], width=256, height=256,
    )
    spec.add_texture(
        name="or_floor", type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
        rgb1=[0.28, 0.32, 0.36], rgb2=[0.2, 0.23, 0.26], width=256, height=256,
        mark=mujoco.mjtMark.mjMARK_EDGE, markrgb=[0.55, 0.6, 0.65],
    )
    floor = spec.add_material(name="or_floor", texrepeat=[1.0, 1.0], texuniform=True, reflectance=0.0)
    floor.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "or_floor"
    floor_z = 0.0
    if terrain is not None:
        vertices = np.asarray(terrain.vertices, dtype=np.float64)
        faces = np.asarray(terrain.faces, dtype=np.int32)
        floor_z = min(0.0, float(vertices[:, 2].min())) - FLOOR_BELOW_TERRAIN
        spec.add_material(name="or_terrain", rgba=list(TERRAIN_RGBA), reflectance=0.0)
        spec.add_mesh(
            name="or_terrain", uservert=vertices.ravel().tolist(), userface=faces.ravel().tolist(),
            inertia=mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL,
        )
        spec.worldbody.add_geom(
            name="or_terrain", type=mujoco.mjtGeom.mjGEOM_MESH, meshname="or_terrain", material="or_terrain",
            contype=0, conaffinity=0,
        )
    spec.worldbody.add_geom(
        name="or_floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0.0, 0.0, 0.05], material="or_floor",
        pos=[0.0, 0.0, floor_z], contype=0, conaffinity=0,
    )
    try:
        return spec.compile()
    except Exception as error:
        raise ValueError(f"MuJoCo could not compile the render scene of {robot_path}: {error}") from error


def gl_context(width: int, height: int):
    """A current offscreen OpenGL context of the MUJOCO_GL backend (default egl); RuntimeError
    naming the backend and what to install when it cannot be made."""
    backend = os.environ.get("MUJOCO_GL", "").strip().lower() or "egl"
    if backend not in ("egl", "osmesa", "glfw"):
        raise RuntimeError(f"MUJOCO_GL={backend!r}: offscreen rendering needs egl, osmesa or glfw")
    try:
        context = importlib.import_module(f"mujoco.{backend}").GLContext(width, height)
        context.make_current()
    except Exception as error:  # noqa: BLE001 - every backend fails in its own way
        raise RuntimeError(
            f"cannot create an OpenGL context with MUJOCO_GL={backend} ({type(error).__name__}: {error}); "
            "install libEGL (Debian: libegl1, with Mesa for machines without a GPU) for egl, or "
            "libOSMesa (libosmesa6) and set MUJOCO_GL=osmesa"
        ) from error
    return context


def render_frames(
    model: mujoco.MjModel,
    qpos: np.ndarray,
    keypoints: np.ndarray | None = None,
    *,
    width: int = 640,
    height: int = 480,
    scenery: np.ndarray | None = None,
    azimuth: float = 135.0,
    elevation: float = -15.0,
    keypoint_radius: float = 0.025,
) -> Iterator[np.ndarray]:
    """Yield one (height, width, 3) uint8 RGB image per row of qpos (T, nq) of the render
    model (scene_model), with keypoints (T, J, 3) drawn as spheres when given.

    Camera (camera_view), at azimuth and elevation degrees: scenery None follows the robot;
    scenery (N, 3) points (the terrain's) fixes it on the robot's boxes of every frame and those
    points. The OpenGL context lives while the generator does.
    """
    qpos = np.asarray(qpos, dtype=np.float64)
    if qpos.ndim != 2 or qpos.shape[1] != model.nq:
        raise ValueError(f"qpos must have shape (T, {model.nq}) for this model, got {qpos.shape}")
    if keypoints is not None:
        keypoints = np.asarray(keypoints, dtype=np.float64)
        if keypoints.ndim != 3 or keypoints.shape[0] != len(qpos) or keypoints.shape[2] != 3:
            raise ValueError(f"keypoints must have shape ({len(qpos)}, J, 3), got {keypoints.shape}")
    if width > model.vis.global_.offwidth or height > model.vis.global_.offheight:
        raise ValueError(
            f"{width} x {height} pixels exceed the model's offscreen buffer "
            f"{model.vis.global_.offwidth} x {model.vis.global_.offheight} (see scene_model)"
        )
    boxes = robot_boxes(model, qpos)
    fovy, aspect = float(model.vis.global_.fovy), width / height
    if scenery is None:
        lookats = boxes.mean(axis=1)  # (T, 3)
        distance = max(camera_view(lower, upper, fovy, aspect)[1] for lower, upper in boxes)
    else:
        scenery = np.asarray(scenery, dtype=np.float64).reshape(-1, 3)
        lower = np.minimum(boxes[:, 0].min(axis=0), scenery.min(axis=0, initial=np.inf))
        upper = np.maximum(boxes[:, 1].max(axis=0), scenery.max(axis=0, initial=-np.inf))
        lookat, distance = camera_view(lower, upper, fovy, aspect)
        lookats = np.broadcast_to(lookat, (len(qpos), 3))
    context = gl_context(width, height)
    mjr = None
    try:
        mjr = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, mjr)
        data = mujoco.MjData(model)
        extra = 0 if keypoints is None else keypoints.shape[1]
        scene = mujoco.MjvScene(model, maxgeom=model.ngeom + extra + 64)
        option, perturb, camera = mujoco.MjvOption(), mujoco.MjvPerturb(), mujoco.MjvCamera()
        camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        camera.distance, camera.azimuth, camera.elevation = distance, azimuth, elevation
        viewport = mujoco.MjrRect(0, 0, width, height)
        image = np.empty((height, width, 3), dtype=np.uint8)
        size, rotation = np.array([keypoint_radius, 0.0, 0.0]), np.eye(3).ravel()
        rgba = np.asarray(KEYPOINT_RGBA, dtype=np.float32)
        for t, q in enumerate(qpos):
            data.qpos[:] = q
            mujoco.mj_kinematics(model, data)
            mujoco.mj_camlight(model, data)
            camera.lookat[:] = lookats[t]
            mujoco.mjv_updateScene(model, data, option, perturb, camera, mujoco.mjtCatBit.mjCAT_ALL, scene)
            for point in () if keypoints is None else keypoints[t]:
                mujoco.mjv_initGeom(scene.geoms[scene.ngeom], mujoco.mjtGeom.mjGEOM_SPHERE, size, point, rotation, rgba)
                scene.ngeom += 1
            mujoco.mjr_render(viewport, scene, mjr)
            mujoco.mjr_readPixels(image, None, viewport, mjr)
            yield np.flipud(image).copy()
    finally:
        if mjr is not None:
            mjr.free()
        context.free()


def write_mp4(path: str | os.PathLike, frames: Iterable[np.ndarray], fps: float) -> Path:
    """Encode (H, W, 3) uint8 frames to an H.264 mp4 at fps frames/s (yuv420p, which every
    player reads; H and W must be even), written atomically. Needs imageio-ffmpeg."""
    try:
        import imageio_ffmpeg
    except ImportError as error:
        raise RuntimeError("writing a video needs imageio-ffmpeg: pip install 'omniretarget-jax[video]'") from error
    frames = iter(frames)
    first = next(frames, None)
    if first is None:
        raise ValueError(f"{path}: no frames to write")
    height, width = first.shape[:2]
    if height % 2 or width % 2:
        raise ValueError(f"{path}: frame size {width} x {height} must be even for yuv420p")

    def encode(temporary: Path) -> None:
        writer = imageio_ffmpeg.write_frames(
            str(temporary), (width, height), fps=float(fps), codec="libx264", pix_fmt_out="yuv420p",
            macro_block_size=2, output_params=["-f", "mp4"],
        )
        with warnings.catch_warnings():
            # JAX warns on every fork; subprocess's fork runs no Python before exec'ing ffmpeg.
            warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning)
            writer.send(None)  # starts ffmpeg
        try:
            writer.send(np.ascontiguousarray(first))
            for frame in frames:
                writer.send(np.ascontiguousarray(frame))
        finally:
            writer.close()

    return write_atomic_file(path, encode)


def save_video(
    path: str | os.PathLike,
    robot_path: str | os.PathLike,
    qpos: np.ndarray,
    framerate: float,
    keypoints: np.ndarray | None = None,
    terrain=None,
    *,
    width: int = 640,
    height: int = 480,
) -> Path:
    """Render qpos (T, 7 + DOF) of the robot at robot_path, on terrain (None: flat ground; a
    trimesh.Trimesh otherwise, kept whole in view), with keypoints (T, J, 3), to an mp4 at
    framerate."""
    model = scene_model(robot_path, terrain, width=width, height=height)
    scenery = None if terrain is None else np.asarray(terrain.vertices)
    frames = render_frames(model, qpos, keypoints, width=width, height=height, scenery=scenery)
    return write_mp4(path, frames, framerate)
