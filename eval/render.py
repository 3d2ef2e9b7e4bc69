"""Visual check of one episode: MuJoCo's passive viewer, or an offscreen video.

Both show :func:`build_render_model`: the physics model plus display-only elements (the Go2's STL
meshes from example-robot-data, a checker floor (0.5 m squares, grid lines every metre), a sky), with the goal
sequence (numbered arrows, reach-threshold discs; grey once reached) and the trajectory so far
drawn on top. The simulation never sees this model: it steps its own, and each frame copies the
state across.

Offscreen rendering needs an OpenGL backend chosen *before* MuJoCo is imported, through
``MUJOCO_GL``: ``egl`` (GPU, or Mesa's EGL) or ``osmesa`` (pure CPU: Debian's ``libosmesa6``,
~100 ms per 320×240 frame); see :mod:`smoothturn.gl`. ``.mp4`` needs ``imageio`` with
``imageio-ffmpeg``; without them the video is written as a GIF (Pillow) next to the requested name.
"""
from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from smoothturn import go2
from smoothturn.gl import GL_HINT, RenderError, no_gl_message  # noqa: F401 — GL_HINT, RenderError re-exported
from smoothturn.sim import SimConfig

from .episode import EpisodeBatch

#: Display colours (RGBA): trunk and thighs light grey like the robot's shell, calves and feet dark.
_SHELL, _DARK = (0.78, 0.79, 0.80, 1.0), (0.16, 0.16, 0.18, 1.0)
_GOAL, _GOAL_DONE, _TRAIL = (0.10, 0.35, 0.95, 0.9), (0.55, 0.55, 0.55, 0.6), (1.0, 0.45, 0.05, 1.0)
#: The follow camera: distance [m], elevation [deg], how fast it catches up [1/s], and the fraction of
#: the way to the current goal it looks ahead of the robot.
_CAM_DISTANCE, _CAM_ELEVATION, _CAM_RATE, _CAM_LEAD = 4.0, -30.0, 3.0, 0.35
#: A trajectory point is kept when the robot has moved this far [m] since the last one.
_TRAIL_STEP = 0.04


def build_render_model():
    """The Go2 model to look at: :func:`smoothturn.go2.build_mj_spec` plus display-only elements.

    Adds, and nothing else: the STL meshes of :func:`smoothturn.go2.mesh_visuals` as geoms that
    never collide (contype = conaffinity = 0, no mass, group 2), a checker floor texture (0.5 m
    squares, grid lines every metre), a gradient sky, fog past 6 m, a brighter headlight and no
    shadows (shadow maps speckle the floor); the physics model's capsule/box stand-ins move to the
    hidden group 3 and the foot spheres turn transparent. Bodies, joints, actuators, inertias and
    colliding geoms are those of the physics model, so its state (``mjSTATE_FULLPHYSICS``) copies
    across one to one (``tests/test_eval.py`` checks that both step identically).
    """
    import mujoco

    spec = go2.build_mj_spec()
    for g in spec.geoms:
        if g.contype == 0 and g.conaffinity == 0:
            g.group = 3  # the physics model's visual capsules and trunk box: replaced by the meshes
        elif g.name in go2.FOOT_NAMES:
            g.rgba = [0, 0, 0, 0]  # collision spheres, inside the foot meshes
    for i, (body, stl, T) in enumerate(go2.mesh_visuals()):
        mesh = spec.add_mesh(name=f"vis{i}_{stl.stem}", file=str(stl))
        mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, T[:3, :3].ravel())
        dark = any(part in stl.stem for part in ("calf", "foot"))
        g = spec.body(body).add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=mesh.name, pos=T[:3, 3], quat=quat,
                                     rgba=_DARK if dark else _SHELL)
        g.contype = g.conaffinity = 0
        g.group = 2
        g.mass = 0
    grid = spec.add_texture(name="grid", type=mujoco.mjtTexture.mjTEXTURE_2D,
                            builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER, mark=mujoco.mjtMark.mjMARK_EDGE,
                            rgb1=[0.5, 0.54, 0.6], rgb2=[0.41, 0.45, 0.51], markrgb=[0.85, 0.87, 0.9],
                            width=128, height=128)
    mat = spec.add_material(name="grid", texrepeat=[1, 1], texuniform=True, reflectance=0.05)
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = grid.name
    floor = spec.geom("floor")
    floor.material, floor.rgba = mat.name, [1, 1, 1, 1]
    spec.add_texture(name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
                     builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT, rgb1=[0.55, 0.7, 0.9], rgb2=[0.95, 0.97, 1.0],
                     width=256, height=256)
    for light in spec.lights:
        light.castshadow = False
    vis = spec.visual
    vis.headlight.ambient, vis.headlight.diffuse, vis.headlight.specular = [0.35] * 3, [0.45] * 3, [0.1] * 3
    vis.map.znear = 0.01
    vis.rgba.fog = [0.85, 0.9, 0.97, 1.0]
    model = spec.compile()
    model.vis.map.fogstart = 6.0 / model.stat.extent  # fade the floor out from 6 m to 16 m (units of extent)
    model.vis.map.fogend = 16.0 / model.stat.extent
    return model


class _Trail:
    """The base's ``(x, y)`` path so far, one point per ``_TRAIL_STEP`` metres."""

    def __init__(self):
        self.points: list[np.ndarray] = []

    def add(self, xy) -> None:
        xy = np.asarray(xy, dtype=float)
        if not self.points or np.linalg.norm(xy - self.points[-1]) >= _TRAIL_STEP:
            self.points.append(xy.copy())


def _add_geom(scene, kind, size, pos, mat, rgba, label: str = "") -> object | None:
    import mujoco
    if scene.ngeom >= scene.maxgeom:
        return None
    g = scene.geoms[scene.ngeom]
    mujoco.mjv_initGeom(g, kind, np.asarray(size, float), np.asarray(pos, float), np.asarray(mat, float).ravel(),
                        np.asarray(rgba, np.float32))
    g.label = label
    scene.ngeom += 1
    return g


def _overlay(scene, batch: EpisodeBatch, trail: _Trail) -> None:
    """Append to an ``mjvScene``: each goal as a numbered arrow on a disc of the direct-switch radius
    (blue; grey once reached; a fainter disc of the stop-switch radius), and the trajectory so far."""
    import mujoco
    tr = batch.tracker
    k, n = int(tr.k[0]), int(tr.num_goals[0])
    th = tr.thresholds
    radii = [float(np.max(np.atleast_1d(r))) for r in (th.xy, th.xy_stop)]
    for i, (x, y, yaw) in enumerate(tr.goals_w[0, :n]):
        rgba = np.array(_GOAL_DONE if i < k else _GOAL, dtype=np.float32)
        for r, alpha in zip(radii, (0.35, 0.12), strict=True):
            if math.isfinite(r) and r > 0:
                _add_geom(scene, mujoco.mjtGeom.mjGEOM_CYLINDER, [r, 0.002, 0], [x, y, 0.003 + 0.001 * alpha],
                          np.eye(3), [*rgba[:3], alpha])
        a = np.array([x, y, 0.04])
        b = a + 0.7 * np.array([math.cos(yaw), math.sin(yaw), 0.0])
        g = _add_geom(scene, mujoco.mjtGeom.mjGEOM_ARROW, [0, 0, 0], [0, 0, 0], np.eye(3), rgba, label=str(i + 1))
        if g is not None:
            mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_ARROW, 0.05, a, b)
    pts = trail.points
    for p0, p1 in zip(pts[:-1], pts[1:], strict=True):
        g = _add_geom(scene, mujoco.mjtGeom.mjGEOM_CAPSULE, [0, 0, 0], [0, 0, 0], np.eye(3), _TRAIL)
        if g is None:
            break
        mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_CAPSULE, 0.012, [*p0, 0.012], [*p1, 0.012])


def _sync(batch: EpisodeBatch, model, data) -> None:
    """Copy env 0's physics state into the render model's ``data`` (same state layout) and run kinematics."""
    import mujoco
    mujoco.mj_setState(model, data, batch.sim.state[0], mujoco.mjtState.mjSTATE_FULLPHYSICS)
    mujoco.mj_forward(model, data)


def play(controller, track, thresholds, seed: int = 0, episode: int = 0, time_limit: float | None = None,
         sim_config: SimConfig | None = None, video: str | None = None, width: int = 480, height: int = 360,
         fps: float = 25.0) -> dict:
    """Run episode ``episode`` of seed ``seed`` (the same one ``evaluate`` runs) and show or record it.

    Without ``video``: MuJoCo's passive viewer in real time (needs a display). With ``video``
    (``.mp4``/``.gif``): offscreen frames at ``fps``. Returns the episode record (plus ``"video"``).
    Raises RenderError with a fix when no display / GL backend is available. ``time_limit`` None:
    the track's own (:meth:`Track.effective_time_limit`).
    """
    from smoothturn.controllers import make
    ctrl = make(controller) if isinstance(controller, str) else controller
    time_limit = track.effective_time_limit() if time_limit is None else time_limit
    batch = EpisodeBatch(ctrl, track, thresholds, [episode], seed, time_limit,
                         SimConfig() if sim_config is None else sim_config, traj_episodes=[])
    if video is None:
        _play_viewer(batch)
        record = batch.records()[0]
    else:
        path = _record_video(batch, Path(video), width, height, fps)
        record = batch.records()[0]
        record["video"] = str(path)
    return record


class _FollowCamera:
    """A free camera that follows the robot, aimed a little toward its current goal so that the goal
    stays in view; fixed azimuth (behind-left of the track's overall direction), so that turns read
    as turns; it catches up at ``_CAM_RATE``."""

    def __init__(self, track, xy):
        import mujoco
        self.cam = mujoco.MjvCamera()
        self.cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        centre = np.asarray(track.goals_w)[:, :2].mean(0) - np.asarray(track.start_w[:2])
        self.cam.azimuth = math.degrees(math.atan2(centre[1], centre[0])) - 30.0
        self.cam.distance, self.cam.elevation = _CAM_DISTANCE, _CAM_ELEVATION
        self.cam.lookat[:] = [xy[0], xy[1], 0.25]

    def update(self, xy, goal_xy, dt: float):
        """Move toward the robot ``xy`` shifted ``_CAM_LEAD`` of the way to ``goal_xy`` (at most 1.5 m)."""
        xy = np.asarray(xy, dtype=float)
        lead = _CAM_LEAD * (np.asarray(goal_xy, dtype=float) - xy)
        target = xy + lead * min(1.0, 1.5 / max(float(np.linalg.norm(lead)), 1e-9))
        self.cam.lookat[:2] += (1.0 - math.exp(-_CAM_RATE * dt)) * (target - self.cam.lookat[:2])
        return self.cam


def _play_viewer(batch: EpisodeBatch) -> None:
    import mujoco
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise RenderError("no display for the viewer (DISPLAY is unset); record a video instead with "
                          "--video out.gif (" + GL_HINT + ")")
    model = build_render_model()
    data = mujoco.MjData(model)
    _sync(batch, model, data)
    trail = _Trail()
    try:
        import mujoco.viewer
        viewer = mujoco.viewer.launch_passive(model, data)
    except Exception as exc:  # noqa: BLE001 — GLFW / display problems come in many types
        raise RenderError(f"cannot open the MuJoCo viewer ({type(exc).__name__}: {exc}); try --video out.gif") from None
    with viewer:
        viewer.cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
        viewer.cam.trackbodyid = model.body("base").id
        viewer.cam.distance, viewer.cam.elevation = _CAM_DISTANCE, _CAM_ELEVATION
        while viewer.is_running():
            t0 = time.perf_counter()
            running = batch.step()
            trail.add(batch.state.base_pos_w[0, :2])
            with viewer.lock():
                _sync(batch, model, data)
                viewer.user_scn.ngeom = 0
                _overlay(viewer.user_scn, batch, trail)
            viewer.sync()
            if not running:
                break
            time.sleep(max(0.0, batch.control_dt - (time.perf_counter() - t0)))


def _record_video(batch: EpisodeBatch, path: Path, width: int, height: int, fps: float) -> Path:
    import mujoco
    suffix = path.suffix.lower()
    if suffix not in (".mp4", ".gif"):
        raise RenderError(f"{path}: video must end in .mp4 or .gif")
    model = build_render_model()
    model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), width)
    model.vis.global_.offheight = max(int(model.vis.global_.offheight), height)
    data = mujoco.MjData(model)
    try:
        renderer = mujoco.Renderer(model, height, width)
    except Exception as exc:  # noqa: BLE001 — ImportError, mujoco.FatalError, AttributeError from a missing lib
        raise RenderError(no_gl_message(exc)) from None
    renderer.scene.flags[mujoco.mjtRndFlag.mjRND_FOG] = True
    every = max(1, int(round(1.0 / (fps * batch.control_dt))))
    trail = _Trail()
    trail.add(batch.state.base_pos_w[0, :2])
    camera = _FollowCamera(batch.track, batch.state.base_pos_w[0, :2])  # settles on its lead in ~1 s
    frames = []

    def grab():
        _sync(batch, model, data)
        goal_xy = batch.tracker.current_goal_w()[0, :2]
        renderer.update_scene(data, camera=camera.update(data.qpos[:2], goal_xy, every * batch.control_dt))
        _overlay(renderer.scene, batch, trail)
        frames.append(renderer.render().copy())

    try:
        grab()
        while batch.step():
            trail.add(batch.state.base_pos_w[0, :2])
            if batch.n % every == 0:
                grab()
        grab()
    finally:
        renderer.close()
    real_fps = 1.0 / (every * batch.control_dt)
    path.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".mp4":
        try:
            import imageio.v2 as imageio
            imageio.mimwrite(path, frames, fps=real_fps)
            return path
        except Exception as exc:  # noqa: BLE001 — imageio or its ffmpeg plugin missing
            path = path.with_suffix(".gif")
            print(f"smoothturn play: cannot write mp4 ({type(exc).__name__}: {exc}; pip install imageio "
                  f"imageio-ffmpeg); writing {path} instead", file=sys.stderr)
    from PIL import Image
    imgs = [Image.fromarray(f) for f in frames]
    imgs[0].save(path, save_all=True, append_images=imgs[1:], duration=int(round(1000 / real_fps)), loop=0)
    return path
