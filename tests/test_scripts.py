"""The GPU shell scripts (scripts/*.sh) on the CPU: they parse, and the session driver
refuses a bad mode and a `wait` with no session under way, before it touches anything."""

import glob
import os
import subprocess

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPTS = sorted(glob.glob(os.path.join(REPO, "scripts", "*.sh")))


@pytest.mark.parametrize("path", SCRIPTS, ids=os.path.basename)
def test_script_parses(path):
    out = subprocess.run(["bash", "-n", path], capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr


def _session(tmp_path, *args):
    env = {**os.environ, "SESSION_DIR": str(tmp_path / "session"), "OUT": str(tmp_path / "out")}
    return subprocess.run(["bash", os.path.join(REPO, "scripts", "gpu_session.sh"), *args], cwd=REPO,
                          env=env, capture_output=True, text=True, timeout=60)


def test_session_driver_refuses_a_bad_mode(tmp_path):
    out = _session(tmp_path, "begin", "1")
    assert out.returncode == 2
    assert "mode must be start or wait, not 'begin'" in out.stderr
    assert not (tmp_path / "session").exists()


def test_session_driver_wait_without_a_session_says_so(tmp_path):
    out = _session(tmp_path, "wait", "1")
    assert out.returncode == 3
    assert "no session under way" in out.stderr
    assert not (tmp_path / "session").exists()


def test_session_driver_start_refuses_a_session_under_way(tmp_path):
    (tmp_path / "session").mkdir()
    (tmp_path / "session" / "started").write_text("0\n")
    out = _session(tmp_path, "start", "1")
    assert out.returncode == 2
    assert "already under way" in out.stderr
    assert sorted(os.listdir(tmp_path / "session")) == ["started"]
