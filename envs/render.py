"""Rendering of jaxvm tasks through MuJoCo's renderer on the exported MJCF, and a video writer.

``MujocoRenderer(task)`` loads ``task.mjcf_model()`` (``jaxvm.to_mjcf`` of the task's model) into
MuJoCo, sets ``MjData.qpos = task.render_qpos(state)`` for one unbatched EnvState, draws the
task's ``markers(state)`` (points such as the target, as small green spheres) and renders an
``(height, width, 3)`` uint8 image with ``mujoco.Renderer``.

Headless OpenGL: MuJoCo picks its GL backend from ``MUJOCO_GL`` when it is first imported. If
that is unset on Linux without a display, the default (GLFW) cannot open a window, so
:func:`ensure_headless_gl` switches MuJoCo's context class to EGL (Mesa's software EGL works on a
CPU-only machine; it is part of the Debian image this project runs on) or, failing that, OSMesa
(needs ``libosmesa6``). Set ``MUJOCO_GL=egl`` or ``osmesa`` yourself to choose. Mesa's GL loads
its own LLVM, which crashes a later ``import triton`` (torch's GPU compiler): triton, when
installed, is imported before the first GL context (:func:`preload_triton`).

``VideoWriter(path, fps)`` writes frames to ``.mp4`` (imageio with imageio-ffmpeg), ``.gif``
(Pillow, which matplotlib already needs) or, for any other path, a folder of PNG frames.
"""

from __future__ import annotations

import contextlib
import os
import platform
import sys
import warnings
from pathlib import Path

import mujoco
import numpy as np

MARKER_RGBA = np.array([0.1, 0.9, 0.2, 0.8], np.float32)
MARKER_RADIUS = 0.05


def preload_triton():
    """Import triton (if installed, e.g. with torch) before Mesa's GL loads its LLVM: importing
    triton after a Mesa EGL/OSMesa context exists crashes the process (two LLVMs, one symbol
    namespace), and torch imports triton lazily (e.g. building an SB3 optimizer)."""
    import importlib.util

    if "triton" not in sys.modules and importlib.util.find_spec("triton") is not None:
        try:
            import triton  # noqa: F401
        except Exception:  # noqa: BLE001 - a broken triton only matters to torch itself
            pass


def ensure_headless_gl() -> str:
    """Make MuJoCo's offscreen context headless when no backend was chosen; returns its name."""
    from mujoco.rendering.classic import gl_context

    preload_triton()
    chosen = os.environ.get("MUJOCO_GL", "").lower().strip()
    if chosen or platform.system() != "Linux" or os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return chosen or "default"
    errors = []
    for name in ("egl", "osmesa"):
        try:
            module = __import__(f"mujoco.{name}", fromlist=["GLContext"])
            ctx = module.GLContext(1, 1)  # probe: a context can be made and made current
            ctx.make_current()
            ctx.free()
        except Exception as e:  # noqa: BLE001 - any failure means try the next backend
            errors.append(f"{name}: {e}")
            continue
        gl_context.GLContext = module.GLContext
        os.environ["MUJOCO_GL"] = name
        return name
    raise RuntimeError("no headless OpenGL backend for MuJoCo (tried EGL and OSMesa: "
                       + "; ".join(errors) + "); install libegl-mesa0 or libosmesa6, or set MUJOCO_GL")


class MujocoRenderer:
    """Renders one task's states (see the module docstring)."""

    def __init__(self, task, width: int = 480, height: int = 360, camera: str | int | None = None):
        if width < 1 or height < 1:
            raise ValueError(f"render width and height must be positive, got {width}x{height}")
        self.task, self.width, self.height = task, int(width), int(height)
        self.backend = ensure_headless_gl()
        self.model = mujoco.MjModel.from_xml_string(task.mjcf_model())
        self.model.vis.global_.offwidth = max(self.width, self.model.vis.global_.offwidth)
        self.model.vis.global_.offheight = max(self.height, self.model.vis.global_.offheight)
        self.model.vis.headlight.ambient[:] = 0.35
        self.model.vis.headlight.diffuse[:] = 0.6
        self.data = mujoco.MjData(self.model)
        self.camera = self.default_camera(self.model) if camera is None else camera
        self._renderer = None

    @staticmethod
    def default_camera(model) -> mujoco.MjvCamera:
        """A free camera looking at the model's centre from above one side."""
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.lookat[:] = model.stat.center
        cam.distance, cam.azimuth, cam.elevation = 1.5 * model.stat.extent, 135.0, -25.0
        return cam

    def render(self, state) -> np.ndarray:
        """``(height, width, 3)`` uint8 image of one unbatched EnvState."""
        markers = self.task.markers(state) if hasattr(self.task, "markers") else {}
        return self.draw(self.task.render_qpos(state), markers)

    def draw(self, qpos, markers=None) -> np.ndarray:
        """``(height, width, 3)`` uint8 image of the MJCF at ``qpos`` (``MjData.qpos``, e.g.
        ``jaxvm.mjcf.to_mujoco_state`` of a recorded jaxvm.State) with ``markers`` ({name: points})."""
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, self.height, self.width)
        qpos = np.asarray(qpos, np.float64)
        if qpos.shape != (self.model.nq,):
            raise ValueError(f"qpos has shape {qpos.shape}, the MJCF has nq = {self.model.nq}")
        self.data.qpos[:] = np.nan_to_num(qpos)
        mujoco.mj_kinematics(self.model, self.data)
        self._renderer.update_scene(self.data, camera=self.camera)
        markers = markers or {}
        scene = self._renderer.scene
        for point in markers.values():
            for p in np.asarray(point, np.float64).reshape(-1, 3):
                if scene.ngeom >= scene.maxgeom or not np.all(np.isfinite(p)):
                    break
                mujoco.mjv_initGeom(scene.geoms[scene.ngeom], mujoco.mjtGeom.mjGEOM_SPHERE,
                                    np.full(3, MARKER_RADIUS), p, np.eye(3).ravel(), MARKER_RGBA)
                scene.ngeom += 1
        return self._renderer.render().copy()

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


@contextlib.contextmanager
def ffmpeg_subprocess():
    """JAX warns at every fork (threads + fork can deadlock); imageio-ffmpeg's fork execs ffmpeg
    at once, which is safe, so that one warning is silenced here."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="os.fork", category=RuntimeWarning)
        yield


class VideoWriter:
    """Write RGB frames to ``.mp4`` (imageio + imageio-ffmpeg), ``.gif`` (Pillow) or a PNG folder."""

    def __init__(self, path, fps: float = 20.0):
        if fps <= 0:
            raise ValueError(f"fps must be positive, got {fps}")
        self.path, self.fps, self.frames, self._writer = Path(path), float(fps), 0, None
        self.kind = {".mp4": "mp4", ".gif": "gif"}.get(self.path.suffix.lower(), "png")
        self._gif = []
        if self.kind == "mp4":
            import imageio.v2 as imageio  # needs imageio-ffmpeg (ships its own ffmpeg binary)

            self.path.parent.mkdir(parents=True, exist_ok=True)
            with ffmpeg_subprocess():
                self._writer = imageio.get_writer(self.path, fps=self.fps, codec="libx264", macro_block_size=1)
        elif self.kind == "png":
            self.path.mkdir(parents=True, exist_ok=True)
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)

    def append(self, frame):
        frame = np.asarray(frame)
        if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
            raise ValueError(f"a frame must be (H, W, 3) uint8, got {frame.shape} {frame.dtype}")
        if self.kind == "mp4":
            with ffmpeg_subprocess():
                self._writer.append_data(frame)
        elif self.kind == "gif":
            self._gif.append(frame)
        else:
            from PIL import Image

            Image.fromarray(frame).save(self.path / f"frame_{self.frames:05d}.png")
        self.frames += 1

    def close(self):
        if self.kind == "mp4" and self._writer is not None:
            with ffmpeg_subprocess():
                self._writer.close()
            self._writer = None
        elif self.kind == "gif" and self._gif:
            from PIL import Image

            images = [Image.fromarray(f) for f in self._gif]
            images[0].save(self.path, save_all=True, append_images=images[1:], duration=1000.0 / self.fps, loop=0)
            self._gif = []

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def record_episode(env, policy, path, seed: int | None = None, max_steps: int | None = None, fps=None):
    """Roll out ``policy(obs) -> action`` in a single Gymnasium env made with ``render_mode="rgb_array"``
    and write the frames to ``path``; returns ``(episode return, number of frames)``."""
    if env.render_mode != "rgb_array":
        raise ValueError(f"record_episode needs render_mode='rgb_array', the env has {env.render_mode!r}")
    fps = fps or env.metadata.get("render_fps", 20)
    obs, _ = env.reset(seed=seed)
    total, steps = 0.0, 0
    with VideoWriter(path, fps) as video:
        video.append(env.render())
        while max_steps is None or steps < max_steps:
            obs, reward, terminated, truncated, _ = env.step(policy(obs))
            total, steps = total + float(reward), steps + 1
            video.append(env.render())
            if terminated or truncated:
                break
    return total, video.frames
