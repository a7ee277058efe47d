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


def _metrics(scenario, agent, successes, gated=False):
    n = 4
    return {"scenario": scenario, "agent": agent, "residual_gate": gated, "episodes": n,
            "successes": successes, "success_rate": successes / n, "success_rate_ci95": [0.1, 0.9],
            "falls_by_reason": {"mpc_infeasible": n - successes, "fall": 0},
            "footstep_deviation_m": {"mean": 0.01, "max": 0.02},
            "com_velocity_error_mps": {"mean": 0.03}, "interventions_per_episode": 1.5,
            "device": "cpu"}


def test_report_collect_rebuilds_table_and_index_from_parallel_results(tmp_path):
    import json

    layout = {"sim3/sim3_nominal": _metrics("sim3", "nominal", 0),
              "sim1/sim1_hybrid@100": _metrics("sim1", "hybrid@100", 3),
              "gated/sim1_hybrid": _metrics("sim1", "hybrid@100", 4, gated=True),
              "sim1/sim1_nominal": _metrics("sim1", "nominal", 1)}
    for rel, m in layout.items():
        (tmp_path / rel).mkdir(parents=True)
        (tmp_path / rel / "metrics.json").write_text(json.dumps(m))
    def sweep(agent, limit):
        return {"kind": "slope", "agent": agent, "unit": "deg", "episodes_per_point": 2,
                "limits": {d: {"all": limit, "any": limit + 1} for d in ("+X", "-X", "+Y", "-Y")}}
    for folder, agent, limit in (("sweep_slope_a3", "approach3@9", 2.0), ("sweep_slope_nom", "nominal", 0.5)):
        (tmp_path / folder).mkdir()
        (tmp_path / folder / "sweep_slope.json").write_text(json.dumps([sweep(agent, limit)]))
    out = _run("report", "--collect", "--out", str(tmp_path))
    assert out.returncode == 0, out.stderr
    rows = [r for r in (tmp_path / "table.md").read_text().splitlines() if r.startswith("| sim")]
    # scenario order, ungated before gated, then agent name
    assert [r.split("|")[1:3] for r in rows] == [
        [" sim1 ", " hybrid@100 "], [" sim1 ", " nominal "], [" sim1 ", " hybrid@100 (residual-gated) "],
        [" sim3 ", " nominal "]]
    assert "| 75.0% |" in rows[0] and "| 3 (mpc_infeasible) |" in rows[1]
    index = (tmp_path / "index.html").read_text()
    assert "'sweep_slope.png'" in index and "gated/sim1_hybrid/footsteps.png" in index
    assert len(json.loads((tmp_path / "table.json").read_text())) == 4
    # the per-agent sweeps merged into one polygon plot, nominal first
    merged = json.loads((tmp_path / "sweep_slope.json").read_text())
    assert [sw["agent"] for sw in merged] == ["nominal", "approach3@9"]
    assert (tmp_path / "sweep_slope.png").stat().st_size > 1000
    # collecting again reads the per-agent files, not its own merged output: a re-run
    # sweep shows up
    (tmp_path / "sweep_slope_nom" / "sweep_slope.json").write_text(json.dumps([sweep("nominal", 1.5)]))
    assert _run("report", "--collect", "--out", str(tmp_path)).returncode == 0
    again = json.loads((tmp_path / "sweep_slope.json").read_text())
    assert [sw["agent"] for sw in again] == ["nominal", "approach3@9"]
    assert again[0]["limits"]["+X"]["all"] == 1.5 and again[1] == merged[1]
    empty = tmp_path / "empty"
    empty.mkdir()
    out = _run("report", "--collect", "--out", str(empty))
    assert out.returncode == 2 and "no metrics.json" in out.stderr
