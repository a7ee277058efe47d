"""Entry points reject bad input with a clear error, before anything compiles."""

import subprocess
import sys

import numpy as np
import pytest

from hrp4_mjx import disturbances
from hrp4_mjx.robot import load_robot


def _run(*args):
    return subprocess.run([sys.executable, "-m", "eval", *args], capture_output=True, text=True,
                          timeout=120)


@pytest.mark.parametrize("plan, needle", [
    ("nowhere", "nowhere"),
    ("[]", "empty"),
    ("[[0.1, 0, NaN]]", "non-finite"),
    ("[[0.1, 0]]", "2 values"),
])
def test_walk_rejects_bad_plans(tmp_path, plan, needle):
    out = _run("walk", "--plan", plan, "--num-envs", "2", "--out", str(tmp_path))
    assert out.returncode != 0
    assert needle in out.stderr
    assert not (tmp_path / "metrics.json").exists()


def test_walk_rejects_bad_flags(tmp_path):
    out = _run("walk", "--num-envs", "0", "--out", str(tmp_path))
    assert out.returncode == 2 and "num_envs" in out.stderr
    out = _run("walk", "--push-force", "1,2", "--out", str(tmp_path))
    assert out.returncode == 2 and "1,2" in out.stderr
    out = _run("bench", "--num-envs", "0,4", "--out", str(tmp_path))
    assert out.returncode == 2 and "0,4" in out.stderr


def test_slope_field_is_mass_times_gravity_change():
    robot = load_robot()
    tx, ty, g = 0.05, -0.02, 9.81
    wrench = np.asarray(disturbances.slope_wrench(robot, g, tx, ty))
    g_tilted = np.array([-g * np.sin(ty), g * np.cos(ty) * np.sin(tx), -g * np.cos(tx) * np.cos(ty)])
    expected = robot.mj_model.body_mass[:, None] * (g_tilted - np.array([0.0, 0.0, -g]))
    np.testing.assert_allclose(wrench[:, :3], expected, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(wrench[:, 3:], 0.0)
    # |g'| = g: the floor is tilted, gravity is not stronger
    assert np.linalg.norm(g_tilted) == pytest.approx(g)


def test_push_only_on_its_body_while_active():
    robot = load_robot()
    torso = disturbances.body_id(robot, "torso")
    force = np.array([10.0, -5.0, 0.0], np.float32)
    on = np.asarray(disturbances.push_wrench(robot, torso, force, True))
    off = np.asarray(disturbances.push_wrench(robot, torso, force, False))
    np.testing.assert_allclose(on[torso, :3], force)
    assert np.count_nonzero(on) == 2 and np.count_nonzero(off) == 0
    with pytest.raises(ValueError, match="nobody"):
        disturbances.body_id(robot, "nobody")


def test_eval_commands_reject_bad_input_before_compiling(tmp_path):
    out = _run("scenario", "--scenario", "sim9", "--out", str(tmp_path))
    assert out.returncode == 2 and "sim9" in out.stderr
    out = _run("scenario", "--scenario", "sim1", "--episodes", "0", "--out", str(tmp_path))
    assert out.returncode == 2 and "episodes" in out.stderr
    out = _run("scenario", "--scenario", "sim1", "--checkpoint", str(tmp_path / "nope"),
               "--out", str(tmp_path))
    assert out.returncode == 2 and "nope" in out.stderr
    out = _run("sweep-slope", "--angles", "3:1:1", "--out", str(tmp_path))
    assert out.returncode == 2 and "3:1:1" in out.stderr
    out = _run("sweep-push", "--forces=-5,10", "--out", str(tmp_path))
    assert out.returncode == 2 and "-5,10" in out.stderr
    out = _run("report", "--scenarios", "sim1,sim7", "--out", str(tmp_path))
    assert out.returncode == 2 and "sim7" in out.stderr
    out = _run("render", "--scenario", "sim1", "--width", "321", "--out", str(tmp_path / "v.mp4"))
    assert out.returncode == 2 and "321" in out.stderr
    assert not any(tmp_path.iterdir())
