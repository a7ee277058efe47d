"""Headless rendering of a recorded rollout to mp4 (frames drawn from recorded states).

Nothing is re-simulated: each rendered state ``qpos[t]`` is written into one ``MjData``,
the kinematics are recomputed (``mj_kinematics``, ``mj_comPos``, ``mj_camlight``) and
the scene is drawn by ``mujoco.Renderer`` with overlays appended to ``renderer.scene``
after ``update_scene``:

* planned footsteps: flat, semi-transparent blue boxes of the sole size (the model's sole
  geoms by default: the robot spec's sole_size, 0.25 x 0.13 m for HRP-4, 0.20 x 0.13 m
  for TALOS);
* actual (landed) footsteps: orange outlines of the same size;
* pushes: red arrows (``mjGEOM_ARROW``) along the force, the tip at the application
  point (a push given by body: where the force's line through the body's CoM first
  meets the robot), the length the force scaled by ``push_scale`` (default 1/100 m per
  N, the report's scaling), drawn only on frames that cover a tick of the push;
* the CoM path (optional): a green trail of the CoM up to the current frame and a green
  disk at the current CoM's ground projection.

The camera is a free camera whose lookat follows a body (the base by default) at fixed
azimuth / elevation / distance.

OpenGL: MuJoCo picks its GL backend from ``MUJOCO_GL`` (``egl``: headless GPU or Mesa
EGL; ``osmesa``: software, needs libosmesa6; ``glfw``: needs a display). A value already
in the environment is respected; if unset, it is set to ``egl`` here (see below).
"""

from __future__ import annotations

import contextlib
import copy
import importlib
import os
import sys
import warnings
from typing import Iterator, Sequence

import imageio_ffmpeg
import mujoco
import numpy as np

from hrp4_mjx.control import geometry
from hrp4_mjx.control.robots import HRP4, RobotSpec

# HRP-4's sole (length x width, m): kept for callers; the default is the model's own sole
SOLE_SIZE_M = HRP4.sole_size
PUSH_SCALE_M_PER_N = 0.01  # arrow length: 100 N -> 1 m (the report's 1/100 scaling)

PLANNED_RGBA = (0.15, 0.45, 1.0, 0.45)
ACTUAL_RGBA = (1.0, 0.55, 0.0, 1.0)
PUSH_RGBA = (1.0, 0.05, 0.05, 1.0)
COM_RGBA = (0.1, 0.85, 0.2, 1.0)

_GL_BACKENDS = {"egl": "mujoco.egl", "osmesa": "mujoco.osmesa", "glfw": "mujoco.glfw"}
_GL_HELP = ("set MUJOCO_GL before starting Python to one of: egl (headless, GPU or Mesa EGL: "
            "libegl1), osmesa (software, needs libosmesa6), glfw (needs a display)")


# ---------------------------------------------------------------------------------------
# GL context


def _gl_context_module():
    try:
        from mujoco.rendering.classic import gl_context  # mujoco >= 3.4 layout
    except ImportError:
        from mujoco import gl_context  # older layout
    return gl_context


def _sync_gl_backend() -> str:
    """Makes MuJoCo's GLContext class the one MUJOCO_GL names; returns the backend name.

    Needed when `mujoco` was imported before this module with MUJOCO_GL unset (it then
    chose GLFW). Only Linux backends are switched; anything else is left to MuJoCo.
    """
    backend = os.environ.get("MUJOCO_GL", "").strip().lower()
    module = _GL_BACKENDS.get(backend)
    if module is None or not sys.platform.startswith("linux"):
        return backend
    gl_context = _gl_context_module()
    current = getattr(gl_context, "GLContext", None)
    if current is None or current.__module__ != module:
        gl_context.GLContext = importlib.import_module(module).GLContext
    return backend


def make_renderer(mj_model: mujoco.MjModel, width: int, height: int,
                  max_geom: int = 10000) -> mujoco.Renderer:
    """A ``mujoco.Renderer``; RuntimeError naming MUJOCO_GL if no GL context can be made.

    The model's offscreen buffer (``vis.global_.offwidth/offheight``) is enlarged on a
    copy of the model if it is smaller than the requested image.
    """
    model = mj_model
    if model.vis.global_.offwidth < width or model.vis.global_.offheight < height:
        model = copy.copy(mj_model)
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, height)
    # MuJoCo picks its GLContext class from MUJOCO_GL when `mujoco` is imported; unset, it
    # would use GLFW, which needs a display. Importing this module leaves the environment
    # alone: the first renderer defaults MUJOCO_GL to EGL (headless: a GPU or Mesa's
    # software EGL; osmesa is the other headless choice, with libosmesa6), and
    # `_sync_gl_backend` points the already-imported mujoco at the backend it names.
    if not os.environ.get("MUJOCO_GL", "").strip():
        os.environ["MUJOCO_GL"] = "egl"
    backend = os.environ["MUJOCO_GL"]
    try:
        backend = _sync_gl_backend()
        renderer_cls = getattr(mujoco, "Renderer", None)
        if renderer_cls is None:  # its import failed inside `import mujoco`; re-raise why
            renderer_cls = importlib.import_module("mujoco.rendering.classic.renderer").Renderer
        return renderer_cls(model, height=height, width=width, max_geom=max_geom)
    except Exception as exc:  # GL back-ends fail with ImportError, RuntimeError, FatalError...
        raise RuntimeError(
            f"could not create an OpenGL context for rendering with MUJOCO_GL={backend!r} "
            f"({type(exc).__name__}: {exc}); {_GL_HELP}") from exc


# ---------------------------------------------------------------------------------------
# Input checks


def _check_even_size(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value <= 0:
        raise ValueError(f"{name} must be a positive even integer, got {value!r}")
    if value % 2:
        raise ValueError(f"{name} must be even (libx264 with yuv420p), got {value}")
    return int(value)


def _check_qpos(mj_model: mujoco.MjModel, qpos) -> np.ndarray:
    qpos = np.asarray(qpos, dtype=np.float64)
    if qpos.ndim != 2 or qpos.shape[1] != mj_model.nq or qpos.shape[0] < 1:
        raise ValueError(f"qpos must have shape [T >= 1, nq = {mj_model.nq}], got {qpos.shape}")
    bad = ~np.all(np.isfinite(qpos), axis=1)
    if bad.any():
        t = int(np.argmax(bad))
        cols = np.flatnonzero(~np.isfinite(qpos[t])).tolist()
        raise ValueError(f"qpos is not finite at tick {t} (first bad tick; qpos indices {cols[:8]})")
    return qpos


def _check_poses(name: str, poses) -> np.ndarray:
    if poses is None:
        return np.zeros((0, 3))
    arr = np.asarray(poses, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape [N, 3] (x m, y m, yaw rad), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite (row {int(np.argmax(~np.all(np.isfinite(arr), 1)))})")
    return arr


def _check_vec3(name: str, value) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be 3 finite numbers, got {value!r}")
    return arr


def _parse_pushes(mj_model: mujoco.MjModel, pushes) -> list[tuple[int, int, object, np.ndarray]]:
    """[(start, end, point (3,) or body id, force (3,))]; active for start <= tick < end."""
    out = []
    for i, push in enumerate(pushes or ()):
        if isinstance(push, dict):
            unknown = set(push) - {"start", "end", "point", "body", "force"}
            if unknown:
                raise ValueError(f"pushes[{i}]: unknown keys {sorted(unknown)}; "
                                 "expected start, end, force and point or body")
            start, end, force = push.get("start"), push.get("end"), push.get("force")
            point, body = push.get("point"), push.get("body")
        else:
            if len(push) != 4:
                raise ValueError(f"pushes[{i}] must be (tick start, tick end, point [3], force [3]), "
                                 f"got {push!r}")
            start, end, point, force = push
            body = None
        if start is None or end is None or force is None:
            raise ValueError(f"pushes[{i}] needs start, end and force, got {push!r}")
        if int(start) != start or int(end) != end or end < start:
            raise ValueError(f"pushes[{i}]: ticks must be integers with start <= end, got {start}, {end}")
        if (point is None) == (body is None):
            raise ValueError(f"pushes[{i}] needs exactly one of point (world [3]) or body (name)")
        if body is not None:
            where = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_BODY, body) if isinstance(
                body, str) else int(body)
            if not 0 <= where < mj_model.nbody:
                raise ValueError(f"pushes[{i}]: unknown body {body!r}")
        else:
            where = _check_vec3(f"pushes[{i}] point", point)
        out.append((int(start), int(end), where, _check_vec3(f"pushes[{i}] force", force)))
    return out


# ---------------------------------------------------------------------------------------
# Overlay geoms


class _Overlay:
    """Appends user geoms to an MjvScene, respecting maxgeom (counts what did not fit)."""

    def __init__(self, scene: mujoco.MjvScene):
        self.scene = scene
        self.dropped = 0

    def _next(self):
        if self.scene.ngeom >= self.scene.maxgeom:
            self.dropped += 1
            return None
        geom = self.scene.geoms[self.scene.ngeom]
        self.scene.ngeom += 1
        return geom

    def geom(self, gtype, size, pos, mat, rgba):
        geom = self._next()
        if geom is not None:
            mujoco.mjv_initGeom(geom, gtype, np.asarray(size, np.float64), np.asarray(pos, np.float64),
                                np.asarray(mat, np.float64).reshape(9), np.asarray(rgba, np.float32))

    def connector(self, gtype, width, p_from, p_to, rgba):
        geom = self._next()
        if geom is not None:
            p_from, p_to = np.asarray(p_from, np.float64), np.asarray(p_to, np.float64)
            if gtype == mujoco.mjtGeom.mjGEOM_ARROW:
                # MuJoCo draws an arrow geom over only the first half of size[2] (shaft to
                # size[2] / 3, cone tip at size[2] / 2), and mjv_connector sets size[2] to
                # |to - from|: aim at twice the distance so the tip lands on `p_to`.
                p_to = p_from + 2.0 * (p_to - p_from)
            mujoco.mjv_initGeom(geom, gtype, np.zeros(3), np.zeros(3), np.eye(3).reshape(9),
                                np.asarray(rgba, np.float32))
            mujoco.mjv_connector(geom, gtype, width, p_from, p_to)


def _yaw_mat(yaw: float) -> np.ndarray:
    return geometry.yaw_rotation(float(yaw), dim=3, xp=np)


def model_sole_size(mj_model: mujoco.MjModel, spec: RobotSpec = HRP4) -> tuple:
    """(length, width) m of the model's left sole box (the geom named `spec.left_sole`,
    built from the robot spec's sole_size: every robot of robots.ROBOTS names it
    "l_sole"); `spec.sole_size` if the model has no such box."""
    g = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_GEOM, spec.left_sole)
    if g < 0 or mj_model.geom_type[g] != mujoco.mjtGeom.mjGEOM_BOX:
        return tuple(spec.sole_size)
    return (float(2 * mj_model.geom_size[g, 0]), float(2 * mj_model.geom_size[g, 1]))


def _footstep_box(overlay: _Overlay, pose, size, rgba, z=0.0025, half_height=0.0015):
    overlay.geom(mujoco.mjtGeom.mjGEOM_BOX, (size[0] / 2, size[1] / 2, half_height),
                 (pose[0], pose[1], z), _yaw_mat(pose[2]), rgba)


def _footstep_outline(overlay: _Overlay, pose, size, rgba, line=0.012, z=0.0045, half_height=0.002):
    rot = _yaw_mat(pose[2])
    hx, hy, hw = size[0] / 2, size[1] / 2, line / 2
    edges = (((0.0, hy - hw), (hx, hw)), ((0.0, -hy + hw), (hx, hw)),
             ((hx - hw, 0.0), (hw, hy)), ((-hx + hw, 0.0), (hw, hy)))
    for (ox, oy), (sx, sy) in edges:
        centre = np.array([pose[0], pose[1], z]) + rot @ np.array([ox, oy, 0.0])
        overlay.geom(mujoco.mjtGeom.mjGEOM_BOX, (sx, sy, half_height), centre, rot, rgba)


# ---------------------------------------------------------------------------------------
# Rendering


def _body_id(mj_model: mujoco.MjModel, body) -> int:
    idx = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_BODY, body) if isinstance(body, str) else int(body)
    if not 0 <= idx < mj_model.nbody:
        raise ValueError(f"track_body {body!r} is not a body of the model")
    return idx


def _body_surface(mj_model, data, body: int, force: np.ndarray, reach: float = 3.0) -> np.ndarray:
    """Where a ray along `force`, aimed at the body's CoM, first meets the robot.

    A push on a body acts at its CoM, inside the body: an arrow ending there would hide
    its head. Cast from `reach` metres before the CoM, non-static geoms only (not the
    floor); the CoM itself if nothing is hit before it.
    """
    com = data.xipos[body]
    u = force / np.linalg.norm(force)
    start = com - reach * u
    geomid = np.full(1, -1, np.int32)
    dist = mujoco.mj_ray(mj_model, data, start, u, None, 0, -1, geomid)
    return start + dist * u if 0 <= dist < reach else com.copy()


def _iter_frames(mj_model, qpos, *, planned_footsteps, actual_footsteps, pushes, com_path,
                 frame_stride, width, height, track_body, azimuth, elevation, distance,
                 foot_size, push_scale, push_width, com_max_segments, shadows, reflections,
                 stats) -> Iterator[np.ndarray]:
    """Yields the rendered RGB images (H, W, 3) uint8 of ticks 0, k, 2k, ... (validated input)."""
    foot_size = model_sole_size(mj_model) if foot_size is None else foot_size
    com_every = max(1, -(-qpos.shape[0] // max(1, com_max_segments)))
    data = mujoco.MjData(mj_model)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.azimuth, cam.elevation, cam.distance = float(azimuth), float(elevation), float(distance)
    renderer = make_renderer(mj_model, width, height)
    try:
        for t in range(0, qpos.shape[0], frame_stride):
            data.qpos[:] = qpos[t]
            mujoco.mj_kinematics(mj_model, data)
            mujoco.mj_comPos(mj_model, data)
            mujoco.mj_camlight(mj_model, data)
            cam.lookat[:] = data.xpos[track_body]
            renderer.update_scene(data, camera=cam)
            renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = bool(shadows)
            renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = bool(reflections)
            overlay = _Overlay(renderer.scene)
            for pose in planned_footsteps:
                _footstep_box(overlay, pose, foot_size, PLANNED_RGBA)
            for pose in actual_footsteps:
                _footstep_outline(overlay, pose, foot_size, ACTUAL_RGBA)
            if com_path is not None:
                # fixed sample ticks (0, k, 2k, ...) + the current one: the trail doesn't jitter
                idx = np.append(np.arange(0, t, com_every), t)
                for a, b in zip(idx[:-1], idx[1:], strict=True):
                    overlay.connector(mujoco.mjtGeom.mjGEOM_CAPSULE, 0.006, com_path[a], com_path[b],
                                      COM_RGBA)
                overlay.geom(mujoco.mjtGeom.mjGEOM_CYLINDER, (0.03, 0.003, 0.0),
                             (com_path[t, 0], com_path[t, 1], 0.006), np.eye(3), COM_RGBA)
            for start, end, where, force in pushes:
                # a frame stands for ticks [t, t + frame_stride): show pushes touching them
                if start < t + frame_stride and end > t and np.any(force):
                    point = _body_surface(mj_model, data, where, force) if isinstance(where, int) else where
                    overlay.connector(mujoco.mjtGeom.mjGEOM_ARROW, push_width,
                                      point - push_scale * force, point, PUSH_RGBA)
            stats["dropped_geoms"] += overlay.dropped
            yield renderer.render()
    finally:
        renderer.close()


def _prepare(mj_model, qpos, planned_footsteps, actual_footsteps, pushes, com_path, frame_stride,
             width, height, track_body, camera):
    if not all(np.isfinite(v) for v in camera) or camera[2] <= 0:
        raise ValueError(f"azimuth, elevation, distance must be finite, distance > 0, got {camera}")
    if isinstance(frame_stride, bool) or not isinstance(frame_stride, (int, np.integer)) or frame_stride < 1:
        raise ValueError(f"frame_stride must be an integer >= 1, got {frame_stride!r}")
    width = _check_even_size("width", width)
    height = _check_even_size("height", height)
    qpos = _check_qpos(mj_model, qpos)
    planned = _check_poses("planned_footsteps", planned_footsteps)
    actual = _check_poses("actual_footsteps", actual_footsteps)
    if com_path is not None:
        com_path = np.asarray(com_path, dtype=np.float64)
        if com_path.shape != (qpos.shape[0], 3):
            raise ValueError(f"com_path must have shape [T = {qpos.shape[0]}, 3], got {com_path.shape}")
        bad = ~np.all(np.isfinite(com_path), axis=1)
        if bad.any():
            raise ValueError(f"com_path is not finite at tick {int(np.argmax(bad))}")
    return (qpos, planned, actual, _parse_pushes(mj_model, pushes), com_path, int(frame_stride),
            width, height, _body_id(mj_model, track_body))




def render_frames(mj_model: mujoco.MjModel, qpos, *, planned_footsteps=None, actual_footsteps=None,
                  pushes: Sequence | None = None, com_path=None, frame_stride: int = 1,
                  width: int = 640, height: int = 480, track_body="base", azimuth: float = 140.0,
                  elevation: float = -20.0, distance: float = 3.0, foot_size=None,
                  push_scale: float = PUSH_SCALE_M_PER_N, push_width: float = 0.02,
                  com_max_segments: int = 200, shadows: bool = True,
                  reflections: bool = True) -> np.ndarray:
    """The rendered frames in memory: [F, height, width, 3] uint8, F = ceil(T / frame_stride).

    Same drawing and arguments as :func:`render_rollout` (no file, fps, dt or quality);
    meant for short clips, stills and tests.
    """
    qpos, planned, actual, pushes, com_path, frame_stride, width, height, track_body = _prepare(
        mj_model, qpos, planned_footsteps, actual_footsteps, pushes, com_path, frame_stride, width, height,
        track_body, (azimuth, elevation, distance))
    stats = {"dropped_geoms": 0}
    frames = np.stack(list(_iter_frames(
        mj_model, qpos, planned_footsteps=planned, actual_footsteps=actual, pushes=pushes,
        com_path=com_path, frame_stride=frame_stride, width=width, height=height, track_body=track_body,
        azimuth=azimuth, elevation=elevation, distance=distance, foot_size=foot_size,
        push_scale=float(push_scale), push_width=float(push_width), com_max_segments=int(com_max_segments),
        shadows=shadows, reflections=reflections, stats=stats)))
    _warn_dropped(stats)
    return frames


def render_rollout(mj_model: mujoco.MjModel, qpos, out_path, *, planned_footsteps=None,
                   actual_footsteps=None, pushes: Sequence | None = None, com_path=None,
                   fps: float | None = None, frame_stride: int = 1, width: int = 640, height: int = 480,
                   track_body="base", azimuth: float = 140.0, elevation: float = -20.0,
                   distance: float = 3.0, foot_size=None, push_scale: float = PUSH_SCALE_M_PER_N,
                   push_width: float = 0.02, com_max_segments: int = 200, dt: float | None = None,
                   shadows: bool = True, reflections: bool = True, quality: float = 8.0) -> dict:
    """Renders a recorded rollout to an mp4 (H.264, yuv420p), headless.

    fps defaults to real time, 1 / (dt * frame_stride), with dt the tick period
    (default ``mj_model.opt.timestep``: a control tick is one physics step here).
    quality: imageio-ffmpeg's 1..10 (8 -> x264 crf 10). The video is written to a
    temporary file next to `out_path` and moved there only once complete.

    Args:
      mj_model: the MuJoCo model the states belong to.
      qpos: [T, nq] recorded states (tick t = row t); rendered: ticks 0, k, 2k, ...
      planned_footsteps: [N, 3] x m, y m, yaw rad on the ground (blue filled boxes).
      actual_footsteps: [M, 3] landed sole poses (orange outlines). `walk.landed_soles`
        rows are (foot, x, y, yaw): pass `np.asarray(rows)[:, 1:]`.
      pushes: dicts {start, end, force [3] N, point [3] world m | body name} or tuples
        (start, end, point [3], force [3]); a push acts on ticks start <= t < end and is
        drawn on every frame whose ticks [t, t + frame_stride) meet it, as an arrow of
        length |force| * push_scale whose tip is the point (a body: where the line of
        the force through its CoM, per frame, first meets the robot, so the head shows).
      com_path: [T, 3] CoM per tick (green trail up to the frame + ground projection).
      frame_stride: render every k-th state (>= 1).
      width, height: image size in pixels (even, for yuv420p).
      track_body: body the camera's lookat follows (name or id).
      azimuth, elevation, distance: the free camera's fixed angles (deg) and distance (m).
      foot_size: (length, width) m of the footstep boxes; None: the model's sole
        (`model_sole_size`: the robot spec's sole_size).
      push_scale: arrow metres per newton (1/100: the report's scaling).
      push_width: arrow shaft radius (m).
      com_max_segments: at most this many segments in the CoM trail.
      shadows, reflections: MuJoCo's shadow and floor-reflection passes (off: ~4x faster
        under software GL, e.g. Mesa llvmpipe).
      out_path: the mp4 to write (its folder is created).

    Returns:
      dict(frames=int, path=str, width=int, height=int, fps=float).
    """
    qpos, planned, actual, pushes, com_path, frame_stride, width, height, track_body = _prepare(
        mj_model, qpos, planned_footsteps, actual_footsteps, pushes, com_path, frame_stride, width, height,
        track_body, (azimuth, elevation, distance))
    dt = float(mj_model.opt.timestep if dt is None else dt)
    fps = 1.0 / (dt * frame_stride) if fps is None else fps
    if isinstance(fps, bool) or not np.isfinite(fps) or fps <= 0:
        raise ValueError(f"fps must be a positive finite number, got {fps!r}")
    fps = float(fps)

    out_path = os.fspath(out_path)
    folder, name = os.path.split(os.path.abspath(out_path))
    os.makedirs(folder, exist_ok=True)
    stem, ext = os.path.splitext(name)
    tmp = os.path.join(folder, f".{stem}.partial{ext or '.mp4'}")
    stats = {"dropped_geoms": 0}
    count = 0
    writer = imageio_ffmpeg.write_frames(
        tmp, (width, height), fps=fps, codec="libx264", pix_fmt_out="yuv420p", quality=float(quality),
        macro_block_size=1, ffmpeg_log_level="error")
    try:
        with _quiet_fork():
            writer.send(None)  # start ffmpeg
        frames = _iter_frames(
            mj_model, qpos, planned_footsteps=planned, actual_footsteps=actual, pushes=pushes,
            com_path=com_path, frame_stride=frame_stride, width=width, height=height,
            track_body=track_body, azimuth=azimuth, elevation=elevation, distance=distance,
            foot_size=foot_size, push_scale=float(push_scale), push_width=float(push_width),
            com_max_segments=int(com_max_segments), shadows=shadows, reflections=reflections,
            stats=stats)
        with contextlib.closing(frames):  # closes the renderer even if ffmpeg fails
            for image in frames:
                writer.send(np.ascontiguousarray(image))
                count += 1
        writer.close()
        os.replace(tmp, out_path)
    except BaseException:
        writer.close()
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    _warn_dropped(stats)
    return dict(frames=count, path=out_path, width=width, height=height, fps=fps)


@contextlib.contextmanager
def _quiet_fork():
    """Silences JAX's "os.fork() was called" warning while ffmpeg starts: subprocess
    fork-execs at once and runs no Python (nor JAX) in the child."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning)
        yield


def _warn_dropped(stats):
    if stats["dropped_geoms"]:
        warnings.warn(f"{stats['dropped_geoms']} overlay geoms did not fit in the scene (maxgeom) and "
                      "were not drawn", RuntimeWarning, stacklevel=3)


def finite_prefix(*per_tick) -> int:
    """Number of leading ticks at which every array of `per_tick` ([T, ...] each, the same
    T) is finite: an episode that ended in a non-finite state (a termination reason of
    its own) is rendered up to its last finite tick, where `render_rollout` refuses a
    non-finite row."""
    arrays = [np.asarray(a, dtype=np.float64) for a in per_tick]
    if not arrays or len({a.shape[0] for a in arrays}) != 1:
        raise ValueError(f"per-tick arrays must share their first dimension, got "
                         f"{[a.shape[0] for a in arrays]}")
    ok = np.logical_and.reduce([np.isfinite(a).all(axis=tuple(range(1, a.ndim))) for a in arrays])
    return int(ok.shape[0] if ok.all() else np.argmin(ok))


def count_frames(path) -> int:
    """Number of video frames in `path`, by decoding it (imageio_ffmpeg.read_frames)."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(path)
    gen = imageio_ffmpeg.read_frames(path)
    try:
        with _quiet_fork():
            next(gen)  # starts ffmpeg; yields the metadata
        return sum(1 for _ in gen)
    finally:
        gen.close()


__all__ = ["render_rollout", "render_frames", "count_frames", "finite_prefix", "make_renderer",
           "model_sole_size", "SOLE_SIZE_M", "PUSH_SCALE_M_PER_N"]
