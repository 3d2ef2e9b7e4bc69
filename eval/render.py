"""Visual check of one episode: MuJoCo's passive viewer, or an offscreen video.

Offscreen rendering needs an OpenGL backend chosen *before* MuJoCo is imported, through
``MUJOCO_GL``: ``egl`` (GPU, or Mesa's EGL) or ``osmesa`` (pure CPU: Debian's ``libosmesa6``,
~100 ms per 320×240 frame); see :mod:`smoothturn.gl`. ``.mp4`` needs ``imageio`` with ``imageio-ffmpeg``; without them the
video is written as a GIF (Pillow) next to the requested name.
"""
from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from smoothturn.gl import GL_HINT, RenderError, no_gl_message  # noqa: F401 — GL_HINT, RenderError re-exported
from smoothturn.sim import SimConfig

from .runner import EpisodeBatch


def _goal_markers(scene, goals_w: np.ndarray, k: int) -> None:
    """Append goal arrows (blue; reached ones grey) to an ``mjvScene``."""
    import mujoco
    for i, (x, y, yaw) in enumerate(goals_w):
        if scene.ngeom >= scene.maxgeom:
            return
        g = scene.geoms[scene.ngeom]
        rgba = np.array([0.6, 0.6, 0.6, 0.8] if i < k else [0.1, 0.3, 0.9, 0.9], dtype=np.float32)
        mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_ARROW, np.zeros(3), np.zeros(3), np.eye(3).ravel(), rgba)
        a = np.array([x, y, 0.05])
        b = a + 0.8 * np.array([math.cos(yaw), math.sin(yaw), 0.0])
        mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_ARROW, 0.06, a, b)
        scene.ngeom += 1


def _sync(batch: EpisodeBatch, model, data) -> None:
    import mujoco
    mujoco.mj_setState(model, data, batch.sim.state[0], mujoco.mjtState.mjSTATE_FULLPHYSICS)
    mujoco.mj_forward(model, data)


def play(controller, track, thresholds, seed: int = 0, episode: int = 0, time_limit: float = 10.0,
         sim_config: SimConfig | None = None, video: str | None = None, width: int = 480, height: int = 360,
         fps: float = 25.0) -> dict:
    """Run episode ``episode`` of seed ``seed`` (the same one ``evaluate`` runs) and show or record it.

    Without ``video``: MuJoCo's passive viewer in real time (needs a display). With ``video``
    (``.mp4``/``.gif``): offscreen frames at ``fps``. Returns the episode record (plus ``"video"``).
    Raises RenderError with a fix when no display / GL backend is available.
    """
    from smoothturn.controllers import make
    ctrl = make(controller) if isinstance(controller, str) else controller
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


def _play_viewer(batch: EpisodeBatch) -> None:
    import mujoco
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise RenderError("no display for the viewer (DISPLAY is unset); record a video instead with "
                          "--video out.gif (" + GL_HINT + ")")
    try:
        import mujoco.viewer
        model = batch.sim.models[0]
        data = mujoco.MjData(model)
        _sync(batch, model, data)
        viewer = mujoco.viewer.launch_passive(model, data)
    except Exception as exc:  # noqa: BLE001 — GLFW / display problems come in many types
        raise RenderError(f"cannot open the MuJoCo viewer ({type(exc).__name__}: {exc}); try --video out.gif") from None
    with viewer:
        while viewer.is_running():
            t0 = time.perf_counter()
            running = batch.step()
            with viewer.lock():
                _sync(batch, model, data)
                viewer.user_scn.ngeom = 0
                _goal_markers(viewer.user_scn, batch.tracker.goals_w[0, :batch.tracker.num_goals[0]],
                              int(batch.tracker.k[0]))
            viewer.sync()
            if not running:
                break
            time.sleep(max(0.0, batch.control_dt - (time.perf_counter() - t0)))


def _record_video(batch: EpisodeBatch, path: Path, width: int, height: int, fps: float) -> Path:
    import mujoco
    suffix = path.suffix.lower()
    if suffix not in (".mp4", ".gif"):
        raise RenderError(f"{path}: video must end in .mp4 or .gif")
    model = batch.sim.models[0]
    model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), width)
    model.vis.global_.offheight = max(int(model.vis.global_.offheight), height)
    data = mujoco.MjData(model)
    try:
        renderer = mujoco.Renderer(model, height, width)
    except Exception as exc:  # noqa: BLE001 — ImportError, mujoco.FatalError, AttributeError from a missing lib
        raise RenderError(no_gl_message(exc)) from None
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    goals = batch.track.goals_w
    centre = np.asarray(goals[:, :2]).mean(0) - np.asarray(batch.track.start_w[:2])
    cam.distance, cam.elevation = 5.0, -35.0
    cam.azimuth = math.degrees(math.atan2(centre[1], centre[0])) - 30.0  # look along the track
    every = max(1, int(round(1.0 / (fps * batch.control_dt))))
    frames = []

    def grab():
        _sync(batch, model, data)
        cam.lookat[:] = [data.qpos[0], data.qpos[1], 0.3]
        renderer.update_scene(data, camera=cam)
        _goal_markers(renderer.scene, batch.tracker.goals_w[0, :batch.tracker.num_goals[0]], int(batch.tracker.k[0]))
        frames.append(renderer.render().copy())

    try:
        grab()
        while batch.step():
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
