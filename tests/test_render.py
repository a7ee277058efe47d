"""Headless rendering of recorded states to mp4 (hrp4_mjx.harness.render). CPU, no MJX.

Tests that draw need an OpenGL context (MUJOCO_GL, default egl); they skip, naming the
reason, only when the context cannot be created. The input checks need no GL.
"""

import os

import mujoco
import numpy as np
import pytest

from hrp4_mjx.control.robot import SCENE_XML, initial_qpos, robot_spec
from hrp4_mjx.harness import render

W, H = 160, 120
T = 12


@pytest.fixture(scope="module")
def model():
    return mujoco.MjModel.from_xml_path(SCENE_XML)


@pytest.fixture(scope="module")
def qpos(model):
    """T states: the initial posture with a small base motion (forward, sway, yaw)."""
    q = np.tile(initial_qpos(model, robot_spec("hrp4")), (T, 1))
    s = np.linspace(0.0, 1.0, T)
    q[:, 0] += 0.10 * s
    q[:, 1] += 0.02 * np.sin(2 * np.pi * s)
    yaw = 0.1 * s
    q[:, 3:7] = np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], axis=1)
    return q


@pytest.fixture(scope="module")
def gl(model):
    """Skips (with the reason) only if no GL context can be created."""
    try:
        renderer = render.make_renderer(model, 16, 16)
    except RuntimeError as exc:
        pytest.skip(f"no OpenGL context for rendering: {exc}")
    renderer.close()
    return os.environ.get("MUJOCO_GL")


PLANNED = np.array([[0.0, -0.1, 0.0], [0.0, 0.1, 0.0], [0.15, -0.1, 0.05], [0.3, 0.1, 0.1]])
ACTUAL = PLANNED[:2] + np.array([0.01, 0.0, 0.02])


def _red(img):
    img = img.astype(int)
    return int(np.count_nonzero((img[..., 0] > 150) & (img[..., 1] < 70) & (img[..., 2] < 70)))


def _blue(img):
    img = img.astype(int)
    return int(np.count_nonzero((img[..., 2] > 150) & (img[..., 2] > img[..., 0] + 80)))


def test_finite_prefix_stops_at_the_first_non_finite_tick(model, qpos):
    com = np.zeros((qpos.shape[0], 3))
    assert render.finite_prefix(qpos, com) == qpos.shape[0]  # all finite: every tick
    bad = qpos.copy()
    bad[5, 2] = np.nan
    bad[7:, :] = np.inf
    assert render.finite_prefix(bad, com) == 5
    com_bad = com.copy()
    com_bad[3, 0] = np.nan
    assert render.finite_prefix(qpos, com_bad) == 3  # any array's first bad tick counts
    assert render.finite_prefix(bad[:0], com[:0]) == 0
    with pytest.raises(ValueError, match="first dimension"):
        render.finite_prefix(qpos, com[:2])
    # the trimmed rollout is what render_rollout accepts; the untrimmed one it refuses
    with pytest.raises(ValueError, match="qpos is not finite at tick 5"):
        render._check_qpos(model, bad)
    assert render._check_qpos(model, bad[:5]).shape == (5, model.nq)


def test_render_rollout_writes_mp4(tmp_path, model, qpos, gl):
    com = qpos[:, :3] + np.array([0.0, 0.0, 0.05])
    pushes = [dict(start=3, end=8, body="torso", force=[0.0, 120.0, 0.0]),
              (0, 2, [0.3, 0.0, 1.0], [-80.0, 0.0, 0.0])]
    out = tmp_path / "sub" / "walk.mp4"
    info = render.render_rollout(model, qpos, out, planned_footsteps=PLANNED, actual_footsteps=ACTUAL,
                                 pushes=pushes, com_path=com, frame_stride=1, width=W, height=H)
    assert info == dict(frames=T, path=str(out), width=W, height=H, fps=pytest.approx(100.0))
    assert out.is_file() and out.stat().st_size > 0
    assert render.count_frames(out) == T
    assert not list(out.parent.glob(".*partial*"))  # the temporary file was moved

    # every 5th state: ceil(12 / 5) frames at real time (dt 0.01 s -> 20 fps)
    info = render.render_rollout(model, qpos, tmp_path / "stride.mp4", frame_stride=5, width=W, height=H,
                                 shadows=False, reflections=False)
    assert (info["frames"], info["fps"]) == (3, pytest.approx(20.0))
    assert render.count_frames(tmp_path / "stride.mp4") == 3


def test_overlays_are_drawn(model, qpos, gl):
    kw = dict(width=W, height=H, shadows=False, reflections=False)
    bare = render.render_frames(model, qpos[:3], **kw)
    # a 150 N push (1.5 m arrow) on the torso during tick 1 only
    pushed = render.render_frames(model, qpos[:3], pushes=[dict(start=1, end=2, body="torso",
                                                                force=[0.0, 150.0, 0.0])], **kw)
    assert pushed.shape == (3, H, W, 3) and pushed.dtype == np.uint8
    red_bare, red_pushed = [_red(bare[1]), _red(pushed[1])]
    assert red_pushed > red_bare + 40, (red_bare, red_pushed)
    assert np.abs(pushed[1].astype(int) - bare[1].astype(int)).sum() > 1000
    # no arrow outside the push ticks
    np.testing.assert_array_equal(pushed[0], bare[0])
    np.testing.assert_array_equal(pushed[2], bare[2])

    # a push at a world point: the arrow's tip is there
    point = render.render_frames(model, qpos[:1], pushes=[(0, 1, [0.0, -0.6, 1.0], [0.0, 150.0, 0.0])], **kw)
    assert _red(point[0]) > _red(bare[0]) + 40

    # planned footsteps: blue boxes on the floor
    steps = render.render_frames(model, qpos[:1], planned_footsteps=PLANNED, **kw)
    assert _blue(steps[0]) > _blue(bare[0]) + 20, (_blue(bare[0]), _blue(steps[0]))
    outlined = render.render_frames(model, qpos[:1], actual_footsteps=ACTUAL, **kw)
    assert np.abs(outlined[0].astype(int) - bare[0].astype(int)).sum() > 500


@pytest.mark.parametrize("kwargs, match", [
    (dict(width=161), "width"),
    (dict(height=119), "height"),
    (dict(frame_stride=0), "frame_stride"),
    (dict(planned_footsteps=np.zeros((2, 2))), "planned_footsteps"),
    (dict(com_path=np.zeros((3, 3))), "com_path"),
    (dict(pushes=[(5, 2, [0, 0, 1], [1, 0, 0])]), "start <= end"),
    (dict(pushes=[dict(start=0, end=1, body="nope", force=[1, 0, 0])]), "unknown body"),
    (dict(track_body="nope"), "track_body"),
    (dict(fps=0.0), "fps"),
])
def test_bad_arguments(tmp_path, model, qpos, kwargs, match):
    kw = dict(width=W, height=H) | kwargs
    with pytest.raises(ValueError, match=match):
        render.render_rollout(model, qpos, tmp_path / "x.mp4", **kw)
    assert not (tmp_path / "x.mp4").exists()


def test_bad_qpos(tmp_path, model, qpos):
    with pytest.raises(ValueError, match=f"nq = {model.nq}"):
        render.render_rollout(model, qpos[:, :-1], tmp_path / "x.mp4", width=W, height=H)
    with pytest.raises(ValueError, match="shape"):
        render.render_rollout(model, qpos[0], tmp_path / "x.mp4", width=W, height=H)
    bad = qpos.copy()
    bad[7, 10] = np.nan
    bad[9, 0] = np.inf
    with pytest.raises(ValueError, match="tick 7"):
        render.render_rollout(model, bad, tmp_path / "x.mp4", width=W, height=H)
    with pytest.raises(FileNotFoundError):
        render.count_frames(tmp_path / "missing.mp4")


def test_gl_failure_names_mujoco_gl(model, monkeypatch):
    def broken():
        raise ImportError("Cannot initialize a EGL device display")

    monkeypatch.setattr(render, "_sync_gl_backend", broken)
    with pytest.raises(RuntimeError, match="MUJOCO_GL") as err:
        render.make_renderer(model, W, H)
    assert "osmesa" in str(err.value) and "egl" in str(err.value)


def test_overlay_respects_maxgeom(model, qpos):
    """User geoms past scene.maxgeom are counted, not written (no GL needed)."""
    scene = mujoco.MjvScene(model, maxgeom=model.ngeom + 40)  # room for the model itself
    data = mujoco.MjData(model)
    data.qpos[:] = qpos[0]
    mujoco.mj_kinematics(model, data)
    mujoco.mjv_updateScene(model, data, mujoco.MjvOption(), None, mujoco.MjvCamera(),
                           mujoco.mjtCatBit.mjCAT_ALL, scene)
    free = scene.maxgeom - scene.ngeom
    overlay = render._Overlay(scene)
    for _ in range(free + 4):
        overlay.connector(mujoco.mjtGeom.mjGEOM_ARROW, 0.02, np.zeros(3), np.ones(3), (1, 0, 0, 1))
    assert scene.ngeom == scene.maxgeom and overlay.dropped == 4


def test_footstep_size_defaults_to_the_models_sole(model):
    """The default footstep box is the model's own sole (the robot spec's sole_size), so a
    TALOS rollout is not drawn with HRP-4's feet."""
    assert render.model_sole_size(model) == pytest.approx(robot_spec("hrp4").sole_size)
    assert render.SOLE_SIZE_M == robot_spec("hrp4").sole_size
    spec = mujoco.MjSpec.from_string(
        "<mujoco><worldbody><body><freejoint/><geom name='l_sole' type='box' size='0.1 0.065 0.025'/>"
        "</body></worldbody></mujoco>")
    assert render.model_sole_size(spec.compile()) == pytest.approx(robot_spec("talos").sole_size)
