"""Entry points reject bad input with a clear error, before anything compiles."""

import subprocess
import sys

import numpy as np
import pytest

from hrp4_mjx.control import disturbances
from hrp4_mjx.control.robot import load_robot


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
    out = _run("scenario", "--scenario", "sim1", "--residual-threshold", "0.005", "--out", str(tmp_path))
    assert out.returncode == 2 and "--residual-threshold 0.005" in out.stderr  # without the gate
    out = _run("scenario", "--scenario", "sim1", "--residual-gate", "--residual-threshold", "-0.01",
               "--out", str(tmp_path / "neg"))
    assert out.returncode == 2 and "-0.01" in out.stderr and "--residual-threshold" in out.stderr
    out = _run("sweep-slope", "--angles", "3:1:1", "--out", str(tmp_path))
    assert out.returncode == 2 and "3:1:1" in out.stderr
    out = _run("sweep-push", "--forces=-5,10", "--out", str(tmp_path))
    assert out.returncode == 2 and "-5,10" in out.stderr
    for sweep in ("sweep-push", "sweep-slope"):
        out = _run(sweep, "--residual-threshold", "0.005", "--out", str(tmp_path))
        assert out.returncode == 2 and "--residual-threshold 0.005" in out.stderr  # without the gate
    out = _run("sweep-push", "--residual-kind", "force", "--residual-hold", "20", "--out", str(tmp_path))
    assert out.returncode == 2 and "--residual-kind force" in out.stderr  # without the gate
    out = _run("sweep-push", "--residual-gate", "--residual-hold", "-1", "--out", str(tmp_path))
    assert out.returncode == 2 and "--residual-hold" in out.stderr and "-1" in out.stderr
    out = _run("sweep-push", "--residual-gate", "--residual-kind", "momentum", "--out", str(tmp_path))
    assert out.returncode == 2 and "momentum" in out.stderr
    out = _run("report", "--scenarios", "sim1,sim7", "--out", str(tmp_path))
    assert out.returncode == 2 and "sim7" in out.stderr
    out = _run("render", "--scenario", "sim1", "--width", "321", "--out", str(tmp_path / "v.mp4"))
    assert out.returncode == 2 and "321" in out.stderr
    out = _run("render", "--scenario", "sim1", "--residual-threshold", "0.005",
               "--out", str(tmp_path / "v.mp4"))
    assert out.returncode == 2 and "--residual-threshold 0.005" in out.stderr  # without the gate
    out = _run("render", "--scenario", "sim1", "--residual-gate", "--residual-threshold", "0",
               "--out", str(tmp_path / "v.mp4"))
    assert out.returncode == 2 and "--residual-threshold" in out.stderr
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


# ---------------------------------------------------------------- CLI behaviour
# In-process where possible (main(argv) / the parsers); nothing here compiles a JAX program.

import argparse  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import textwrap  # noqa: E402

from eval import __main__ as eval_cli  # noqa: E402
from train import __main__ as train_cli  # noqa: E402

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _subcommands():
    sub = next(a for a in eval_cli.build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices


def _shown_flags(parser):
    """Optional flags listed in --help (not -h, not hidden aliases)."""
    return [a for a in parser._actions if a.option_strings and a.help is not argparse.SUPPRESS
            and not isinstance(a, argparse._HelpAction)]


def _err_line(capsys):
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err
    assert len(err.splitlines()) == 1, err
    return err


def test_help_shows_every_default():
    parsers = {"train": train_cli.build_parser(), **_subcommands()}
    assert len(parsers) == 12
    for name, parser in parsers.items():
        formatter = parser._get_formatter()
        for action in _shown_flags(parser):
            if action.required or "(required" in action.help:  # train's --out: not with --list-keys
                continue
            text = formatter._get_help_string(action)
            assert "(default:" in text, f"{name} {action.option_strings[0]}: {text!r}"
    # string defaults are shown as typed, and still parsed by the flag's type
    text = _subcommands()["sweep-slope"].format_help()
    assert "(default: 0:8:0.5)" in text
    _, args = eval_cli.parse_args(["sweep-slope", "--out", "x"])
    assert args.angles[:3] == [0.0, 0.5, 1.0] and len(args.angles) == 17


_IMPORTS_AFTER_HELP = textwrap.dedent("""
    import contextlib, io, sys, time
    from eval import __main__ as ev
    from train import __main__ as tr
    t = time.perf_counter()
    for mod, argv in [(tr, ["--help"]), (ev, ["--help"])] + [(ev, [c, "--help"]) for c in {cmds!r}]:
        with contextlib.redirect_stdout(io.StringIO()):
            try:
                mod.main(argv)
            except SystemExit:
                pass
    heavy = sorted({{m.split(".")[0] for m in sys.modules}} & {{"jax", "jaxlib", "mujoco", "brax", "flax"}})
    print(heavy, time.perf_counter() - t)
""")


def test_help_imports_no_jax_or_mujoco():
    cmds = sorted(_subcommands())
    out = subprocess.run([sys.executable, "-c", _IMPORTS_AFTER_HELP.format(cmds=cmds)], cwd=REPO,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    heavy, seconds = out.stdout.rsplit("]", 1)
    assert heavy + "]" == "[]", out.stdout
    assert float(seconds) < 5.0  # every --help together (jax + mujoco alone take ~2.5 s)
    text = subprocess.run([sys.executable, "-m", "train", "--help"], cwd=REPO, capture_output=True,
                          text=True, timeout=60)
    assert text.returncode == 0 and "(default: approach3)" in text.stdout and not text.stderr


def test_list_keys_prints_every_set_key_with_type_and_default(capsys):
    import dataclasses

    from hrp4_mjx.rl import training
    from hrp4_mjx.rl.env_config import FIELD_SECTION, SECTIONS

    def listed(argv, groups=None):
        assert train_cli.main(argv) == 0
        out, group = {}, None
        for line in capsys.readouterr().out.splitlines():
            if line.startswith("  "):
                out[line.split()[0]] = line.split()[1:]
                if groups is not None:
                    groups[line.split()[0]] = group
            else:
                group = line
        return out

    groups = {}
    rows = listed(["--list-keys"], groups)
    train_keys = {f.name for f in dataclasses.fields(training.TrainConfig)}
    assert not train_keys & set(FIELD_SECTION)  # --set routes a key to one config only
    keys = (train_keys - set(train_cli.FLAG_KEYS)) | set(FIELD_SECTION)  # EnvConfig's flat keys
    assert set(rows) == keys
    # EnvConfig's keys grouped by sub-config
    for key, section in FIELD_SECTION.items():
        assert groups[key] == ("EnvConfig:" if section is None else
                               f"EnvConfig.{section} ({SECTIONS[section].__name__}):"), key
    assert groups["learning_rate"] == "TrainConfig:"
    assert rows["learning_rate"] == ["float", "0.001"]
    assert rows["xi"] == ["float", "0.9"]  # under the default preset, approach3
    assert rows["push_force_max"] == ["float", "150.0"]
    assert "num_envs" not in rows
    assert listed(["--list-keys", "--preset", "approach1"])["xi"] == ["float", "0.0"]


@pytest.mark.parametrize("item, needle", [
    ("num_envs=8", "--num-envs"),
    ("num_timesteps=100", "--timesteps"),
    ("seed=1", "--seed"),
    ("preset=hybrid", "--preset"),
    ("lerning_rate=1e-3", "learning_rate"),
    ("start_levle=5", "start_level"),
    ("action=1", "not a TrainConfig or EnvConfig key"),  # a sub-config is not a --set key
    ("xi=1.5", "ActionConfig.xi = 1.5: must be in [0, 1]"),
    ("novalue", "KEY=VALUE"),
])
def test_train_set_names_the_right_flag(tmp_path, capsys, item, needle):
    assert train_cli.main(["--out", str(tmp_path / "run"), "--set", item]) == 2
    assert needle in _err_line(capsys)
    assert not (tmp_path / "run").exists()


def test_train_set_routes_flat_env_keys_to_their_sub_configs(tmp_path, capsys, monkeypatch):
    from hrp4_mjx.rl import training

    seen = {}

    def train(cfg, out, resume=False):
        seen["cfg"] = cfg
        return None, None, {"trained": True}
    monkeypatch.setattr(training, "train", train)
    assert train_cli.main(["--out", str(tmp_path / "run"), "--preset", "hybrid", "--set", "start_level=5",
                           "--set", "xi=0.25", "--set", "eval_plan=straight", "--set", "frame_stack=2",
                           "--set", "learning_rate=0.002"]) == 0
    capsys.readouterr()
    cfg = seen["cfg"]
    assert cfg.learning_rate == 0.002
    assert cfg.env_overrides == (("eval_plan", "straight"), ("frame_stack", 2), ("start_level", 5),
                                 ("xi", 0.25))  # flat in TrainConfig (and its config.json)
    env = cfg.env_config()
    assert (env.levels.start_level, env.action.xi, env.action.gate) == (5, 0.25, True)
    assert (env.evaluation.eval_plan, env.observation.frame_stack) == ("straight", 2)


def _fake_run(root, step=100, preset="approach3"):
    (root / "checkpoints" / f"{step:012d}").mkdir(parents=True)
    (root / "config.json").write_text(json.dumps({"train": {"preset": preset}, "env": {}}))
    return root


def test_train_resume_errors_are_one_line_before_anything_is_written(tmp_path, capsys):
    missing = tmp_path / "missing"
    assert train_cli.main(["--out", str(missing), "--resume"]) == 2
    assert "no checkpoint" in _err_line(capsys) and not missing.exists()
    empty = tmp_path / "empty"
    empty.mkdir()
    assert train_cli.main(["--out", str(empty), "--resume"]) == 2
    assert "no checkpoint" in _err_line(capsys)

    run = _fake_run(tmp_path / "run", step=100, preset="approach3")
    config = (run / "config.json").read_text()
    assert train_cli.main(["--out", str(run), "--resume", "--preset", "hybrid"]) == 2
    err = _err_line(capsys)
    assert "approach3" in err and "hybrid" in err
    assert train_cli.main(["--out", str(run), "--resume", "--timesteps", "100"]) == 2
    err = _err_line(capsys)
    assert "100" in err and "--timesteps" in err
    # a run folder is not restarted silently
    assert train_cli.main(["--out", str(run), "--timesteps", "1000"]) == 2
    assert "--resume" in _err_line(capsys)
    assert (run / "config.json").read_text() == config  # never rewritten


def test_train_init_from_errors_are_one_line(tmp_path, capsys, monkeypatch):
    out = tmp_path / "new"
    assert train_cli.main(["--out", str(out), "--init-from", str(tmp_path / "nowhere")]) == 2
    assert "no such folder" in _err_line(capsys) and not out.exists()
    (tmp_path / "bare").mkdir()
    assert train_cli.main(["--out", str(out), "--init-from", str(tmp_path / "bare")]) == 2
    assert "no checkpoints/" in _err_line(capsys)
    run = _fake_run(tmp_path / "run")
    assert train_cli.main(["--out", str(run), "--resume", "--init-from", str(run)]) == 2
    assert "drop one of them" in _err_line(capsys)
    assert train_cli.main(["--out", str(out), "--init-from", str(run), "--set", "init_gate_logit=2.0"]) == 2
    assert "action_layer_bias=True" in _err_line(capsys)  # a base rate needs the bias and a gate
    from hrp4_mjx.rl import training

    def train(*args, **kwargs):  # what init_params_from raises on a mismatch
        raise ValueError("init_from 'x': its observation has 116 entries and this run's 108")

    monkeypatch.setattr(training, "train", train)
    assert train_cli.main(["--out", str(out), "--init-from", str(run)]) == 2
    assert "116 entries" in _err_line(capsys)


def test_train_resume_value_errors_of_train_exit_2(tmp_path, capsys, monkeypatch):
    from hrp4_mjx.rl import training

    def fail(message):
        def train(*args, **kwargs):
            raise ValueError(message)
        return train

    monkeypatch.setattr(training, "train", fail("--resume: the checkpoint is at step 9 >= num_timesteps"))
    assert train_cli.main(["--out", str(tmp_path / "a")]) == 2
    assert "step 9" in _err_line(capsys)
    monkeypatch.setattr(training, "train", fail("a bug, not a flag"))
    with pytest.raises(ValueError, match="a bug"):  # keeps its traceback
        train_cli.main(["--out", str(tmp_path / "b")])


def test_out_naming_a_file_is_refused(tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("x")
    assert train_cli.main(["--out", str(afile)]) == 2
    assert "afile" in _err_line(capsys)
    assert eval_cli.main(["scenario", "--scenario", "sim1", "--out", str(afile)]) == 2
    assert "existing file" in _err_line(capsys)
    assert eval_cli.main(["bench", "--out", str(afile / "sub")]) == 2
    assert "afile" in _err_line(capsys)
    assert eval_cli.main(["render", "--scenario", "sim1", "--out", str(tmp_path)]) == 2
    assert "folder" in _err_line(capsys)
    assert afile.read_text() == "x"


def test_report_run_folder_error_names_the_flag_used(tmp_path, capsys):
    nope = str(tmp_path / "nope")
    assert eval_cli.main(["report", "--runs", nope, "--out", str(tmp_path / "r")]) == 2
    err = _err_line(capsys)
    assert err.startswith("error: --runs ") and nope in err
    assert eval_cli.main(["report", "--checkpoint", nope, "--out", str(tmp_path / "r")]) == 2
    assert _err_line(capsys).startswith("error: --checkpoint ")
    assert not (tmp_path / "r").exists()


def test_same_flags_across_commands_old_spellings_hidden():
    _, a = eval_cli.parse_args(["report", "--checkpoint", "r1", "r2", "--checkpoint", "r3", "--out", "o"])
    assert a.checkpoint == ["r1", "r2", "r3"] and a.runs is None
    _, a = eval_cli.parse_args(["report", "--runs", "r1", "r2", "--out", "o"])  # README's spelling
    assert a.runs == ["r1", "r2"]
    _, a = eval_cli.parse_args(["sweep-slope", "--checkpoint", "r1", "--checkpoint", "r2", "--out", "o"])
    assert a.checkpoint == ["r1", "r2"]
    for cmd in ("sweep-push", "oracle-sweep-push"):
        assert eval_cli.parse_args([cmd, "--out", "o"])[1].push_body == "torso"
        assert eval_cli.parse_args([cmd, "--push-body", "base", "--out", "o"])[1].push_body == "base"
        assert eval_cli.parse_args([cmd, "--body", "base", "--out", "o"])[1].push_body == "base"
    subs = _subcommands()
    for name, parser in subs.items():
        flags = {s for a in _shown_flags(parser) for s in a.option_strings}
        assert "--body" not in flags and "--runs" not in flags, name
        if "--checkpoint" in {s for a in parser._actions for s in a.option_strings}:
            assert "--checkpoint" in flags
    assert "--runs" not in subs["report"].format_help()
    assert "--push-body" in subs["walk"].format_help() and "--push-body" in subs["sweep-push"].format_help()


def test_negative_values_and_magnitudes(tmp_path, capsys):
    _, a = eval_cli.parse_args(["walk", "--push-force", "-10,0,0", "--slope-x-deg", "-3", "--out", "o"])
    assert a.push_force == (-10.0, 0.0, 0.0) and a.slope_x_deg == -3.0
    for argv in (["--forces", "-100:100:50"], ["--forces=-100:100:50"]):
        with pytest.raises(SystemExit) as e:
            eval_cli.parse_args(["sweep-push", *argv, "--out", str(tmp_path / "p")])
        assert e.value.code == 2
        err = _err_line(capsys)
        assert "-100:100:50" in err and ">= 0" in err and "expected one argument" not in err
    with pytest.raises(SystemExit):
        eval_cli.parse_args(["sweep-slope", "--angles", "nan,1", "--out", "o"])
    assert "nan,1" in _err_line(capsys)
    assert eval_cli._float_grid("0:1:0.5") == [0.0, 0.5, 1.0]


@pytest.mark.parametrize("argv, needle", [
    (["bench", "--ticks", "0"], "--ticks"),
    (["bench", "--ticks", "-5"], "--ticks"),
    (["bench-env", "--agent-steps", "0"], "--agent-steps"),
    (["sweep-push", "--directions", "0"], "--directions"),
    (["sweep-push", "--phases", "0"], "--phases"),
    (["oracle-sweep-push", "--phases", "0"], "--phases"),
    (["render", "--scenario", "sim1", "--stride", "0"], "--stride"),
    (["render", "--scenario", "sim1", "--episode", "-1"], "--episode"),
    (["bench-env", "--approach", "approach9"], "approach9"),
])
def test_bad_counts_exit_2_with_one_line(tmp_path, capsys, argv, needle):
    with pytest.raises(SystemExit) as e:
        eval_cli.main([*argv, "--out", str(tmp_path / "o")])
    assert e.value.code == 2
    assert needle in _err_line(capsys)
    assert not (tmp_path / "o").exists()


def test_plan_velocities_are_bounded():
    from hrp4_mjx.control import plan as plan_lib
    from hrp4_mjx.control.config import ControllerConfig

    cfg, left, right = ControllerConfig(), (0.0, 0.1, 0.0), (0.0, -0.1, 0.0)
    for rows, needle in (([(0.1, 0.0, 0.0), (50.0, 0.0, 0.0)], "50"), ([(0.8, 0.8, 0.0)], "1.13137"),
                         ([(0.0, 0.0, -3.0)], "3 rad/s"), ([(0.1, 0.0, float("inf"))], "non-finite")):
        with pytest.raises(ValueError, match="footstep") as err:
            plan_lib.build_plan(rows, left, right, cfg)
        assert needle in str(err.value)
    edge = [(1.0, 0.0, 2.0), (0.0, -1.0, -2.0)]  # on the bounds: accepted
    assert plan_lib.check_plan_rows(edge) == edge
    for name in plan_lib.NAMED_PLANS:
        plan_lib.check_plan_rows(name)


def test_folders_are_created_only_after_every_check(tmp_path, capsys):
    for argv, needle in ((["walk", "--plan", "[[50, 0, 0]]"], "50 m/s"),
                         (["walk", "--push-body", "head"], "head"),
                         (["bench", "--robot", "r2d2"], "r2d2"),
                         (["sweep-slope", "--plan", "nowhere"], "nowhere"),
                         (["sweep-push", "--push-body", "head"], "head")):
        out = tmp_path / argv[0]
        assert eval_cli.main([*argv, "--out", str(out)]) == 2, argv
        assert needle in _err_line(capsys)
        assert not out.exists(), argv


def test_compat_drops_exactly_the_missing_warp_lines(tmp_path, capsys):
    import importlib.machinery
    import importlib.util

    from hrp4_mjx import compat

    text = ("a\nFailed to import warp: No module named 'warp'\n"
            "Failed to import warp: CUDA driver too old\n"
            "Failed to import mujoco_warp: No module named 'warp'\nb")
    assert compat.drop_warp_missing_lines(text) == "a\nFailed to import warp: CUDA driver too old\nb"
    # the loader that wraps mujoco.mjx.warp's import keeps every other line and raises what it raises
    src = tmp_path / "noisy.py"
    src.write_text("print('Failed to import warp:', ModuleNotFoundError(\"No module named 'warp'\"))\n"
                   "print('kept')\nVALUE = 3\n")
    spec = importlib.util.spec_from_file_location("noisy", src)
    spec.loader = compat._QuietLoader(importlib.machinery.SourceFileLoader("noisy", str(src)))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.VALUE == 3 and capsys.readouterr().out == "kept\n"
    src.write_text("print('before')\nraise RuntimeError('boom')\n")
    spec = importlib.util.spec_from_file_location("noisy2", src)
    spec.loader = compat._QuietLoader(importlib.machinery.SourceFileLoader("noisy2", str(src)))
    with pytest.raises(RuntimeError, match="boom"):
        spec.loader.exec_module(importlib.util.module_from_spec(spec))
    assert capsys.readouterr().out == "before\n"


def test_no_warp_notice_from_the_commands(tmp_path):
    out = subprocess.run([sys.executable, "-c", "import hrp4_mjx.compat, mujoco.mjx; print('done')"],
                         cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout == "done\n", out.stdout + out.stderr
    out = _run("walk", "--num-envs", "0", "--out", str(tmp_path / "w"))  # imports mujoco.mjx
    assert out.returncode == 2 and "num_envs" in out.stderr
    assert "Failed to import" not in out.stdout + out.stderr


def test_mjcf_is_package_data(tmp_path, monkeypatch):
    import tomllib

    from hrp4_mjx.control import robots

    with open(os.path.join(REPO, "pyproject.toml"), "rb") as f:
        st = tomllib.load(f)["tool"]["setuptools"]
    assert "hrp4_mjx.mjcf" in st["packages"] and st["package-dir"]["hrp4_mjx.mjcf"] == "mjcf"
    assert st["package-data"]["hrp4_mjx.mjcf"] == ["*.xml"]
    assert sorted(os.listdir(os.path.join(REPO, "mjcf"))) == ["hrp4.xml", "scene.xml"]
    # an installed wheel has hrp4_mjx/mjcf/; a checkout only the repository's mjcf/
    assert robots.MJCF_DIR == os.path.join(REPO, "mjcf")
    pkg = tmp_path / "site" / "hrp4_mjx"
    (pkg / "mjcf").mkdir(parents=True)
    (pkg / "mjcf" / "scene.xml").write_text("<mujoco/>")
    monkeypatch.setattr(robots, "PACKAGE_DIR", str(pkg))
    assert robots._mjcf_dir() == str(pkg / "mjcf")


@pytest.mark.skipif(not os.path.exists("/proc/self/maps"), reason="counts Linux memory mappings")
def test_free_compiled_code_releases_the_memory_mappings_of_compiled_code():
    """XLA:CPU maps each executable's machine code until it is freed (compat.py): three
    distinct programs add mappings, free_compiled_code returns them."""
    import jax
    import jax.numpy as jnp

    from hrp4_mjx import compat

    def mappings():
        with open("/proc/self/maps") as f:
            return sum(1 for _ in f)

    compat.free_compiled_code()
    before = mappings()
    for k in range(3):
        def chain(x, k=k):
            for i in range(60):
                x = jnp.sin(x) @ x + (i + k)
            return x
        jax.block_until_ready(jax.jit(chain)(jnp.ones((4, 4))))
    grown = mappings()
    compat.free_compiled_code()
    after = mappings()
    assert grown - before > 60, (before, grown)  # measured: ~130 per program
    assert after - before < 0.25 * (grown - before), (before, grown, after)


def test_report_frees_compiled_code_after_every_scenario_and_sweep(tmp_path, monkeypatch):
    """run_report compiles one environment per scenario and agent: each is freed before the
    next, so a long report stays under the mapping cap (no scenario is run: intercepted)."""
    from types import SimpleNamespace

    from hrp4_mjx import compat
    from hrp4_mjx.harness import evaluate, report

    calls = []
    monkeypatch.setattr(compat, "free_compiled_code", lambda: calls.append("free"))
    def fake_scenario(agent, scenario, *args, **kwargs):
        calls.append(scenario)
        return {"scenario": scenario}, None

    monkeypatch.setattr(report, "scenario_outputs", fake_scenario)
    monkeypatch.setattr(evaluate, "sweep_slope", lambda agent, *a, **k: calls.append("slope") or {})
    monkeypatch.setattr(evaluate, "sweep_push", lambda agent, *a, **k: calls.append("push") or {})
    monkeypatch.setattr(report, "save_sweeps", lambda *a, **k: None)
    monkeypatch.setattr(report, "write_report", lambda *a, **k: "table")
    agent = SimpleNamespace(name="nominal")
    report.run_report([agent], ["sim1", "sim3"], 2, str(tmp_path), sweep_episodes=1, angles=(1.0,),
                      forces=(5.0,))
    assert calls == ["sim1", "free", "sim3", "free", "slope", "free", "push", "free"]


def test_push_sweep_phases_spread_the_pushes_over_agent_steps():
    """Episode e of every point is pushed at push_step + e % phases (5 by default, and the
    default's output keys are as before); the force is the point's; phases < 1 is refused."""
    import numpy as np

    from hrp4_mjx.harness import evaluate

    five = evaluate.push_sweep_grid([100.0, 200.0], 7, directions=2, push_step=40)
    np.testing.assert_array_equal(five.forced_push.step, np.tile([40, 41, 42, 43, 44, 40, 41], 4))
    assert five.meta == {"body": "torso", "push_step": 40}
    cycle = evaluate.push_sweep_grid([100.0, 200.0], 14, directions=2, push_step=40, phases=14)
    np.testing.assert_array_equal(cycle.forced_push.step, np.tile(np.arange(40, 54), 4))
    assert cycle.meta["phases"] == 14
    # point order: direction-major, force-minor; 180 deg at 200 N is the last point
    np.testing.assert_allclose(cycle.forced_push.force[-1], [-200.0, 0.0, 0.0], atol=1e-4)
    with pytest.raises(ValueError, match="phases must be >= 1, got 0"):
        evaluate.push_sweep_grid([100.0], 1, phases=0)
