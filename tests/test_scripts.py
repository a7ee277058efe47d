"""The GPU shell scripts (scripts/*.sh) on the CPU: they parse, and the session driver
refuses a bad mode and a `wait` with no session under way, before it touches anything."""

import glob
import os
import subprocess
import sys

import numpy as np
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


def _python3_recorder(tmp_path):
    """(bin folder, log): a `python3` in the bin folder that only appends its arguments to
    the log, so a GPU script run with the folder first on PATH shows what it would run."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    log = tmp_path / "calls.log"
    fake = bin_dir / "python3"
    fake.write_text(f'#!/usr/bin/env bash\necho "$*" >> {log}\n')
    fake.chmod(0o755)
    return bin_dir, log


def test_train_chain_resumes_starts_and_evaluates_each_run(tmp_path):
    """gpu_train_chain.sh with `python3` replaced by a recorder: a run folder under IN is
    resumed, another run starts from INIT_FROM, each gets its own RUN_SETS after the
    profile's (its own PROFILE_<label> in place of PROFILE), and every agent is evaluated
    on EVAL_SCENARIOS and on the push ring."""
    bin_dir, log = _python3_recorder(tmp_path)
    (tmp_path / "in" / "h5" / "checkpoints").mkdir(parents=True)
    profile = tmp_path / "profile.txt"
    profile.write_text("# a comment\nflat_fraction=0.25\n\nlearning_rate=3e-4\n")
    own_profile = tmp_path / "own_profile.txt"
    own_profile.write_text("flat_push_once=True\n")
    env = {**os.environ, "PATH": f"{bin_dir}:{os.environ['PATH']}", "WORK": str(tmp_path / "work"),
           "OUT": str(tmp_path / "out"), "IN": str(tmp_path / "in"), "PROFILE": str(profile),
           "PRESETS": "h5=hybrid a3=approach3", "NUM_ENVS": "64",
           "RUN_SETS_h5": "gate_open_cost=5.0", "INIT_FROM_a3": "agents/approach3",
           "PROFILE_a3": str(own_profile),
           "EVAL_SCENARIOS": "sim1 sim3_hard", "EVAL_PUSH_FORCES": "300", "EVAL_PUSH_EPISODES": "14",
           "EVAL_PUSH_PHASES": "14"}
    out = subprocess.run(["bash", os.path.join(REPO, "scripts", "gpu_train_chain.sh"), "5", "600"],
                         cwd=REPO, env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    calls = log.read_text().splitlines()
    runs = str(tmp_path / "work" / "chain" / "runs")
    train = {c.split("--out ")[1].split()[0]: c for c in calls if c.startswith("-m train")}
    h5, a3 = train[f"{runs}/h5"], train[f"{runs}/a3"]
    assert "--preset hybrid" in h5 and h5.endswith("--resume") and "--init-from" not in h5
    assert "--preset approach3" in a3 and a3.endswith("--init-from agents/approach3")
    # the profile's settings come first, the run's own after them (the later --set wins)
    assert "--set flat_fraction=0.25 --set learning_rate=3e-4 --set gate_open_cost=5.0" in h5
    assert "gate_open_cost" not in a3 and "--num-envs 64" in a3 and "--set max_train_s=5" in a3
    # PROFILE_<label> replaces the shared profile for that run only
    assert "--set flat_push_once=True" in a3 and "flat_fraction" not in a3 and "flat_push_once" not in h5
    evals = sorted(c for c in calls if c.startswith("-m eval"))
    assert len(evals) == 6, evals
    for name in ("h5", "a3"):
        assert (f"-m eval sweep-push --checkpoint {runs}/{name} --forces 300 --episodes 14 "
                f"--phases 14 --out {tmp_path}/work/chain/evals/push_{name}") in evals
        for s in ("sim1", "sim3_hard"):
            assert any(c.startswith(f"-m eval scenario --checkpoint {runs}/{name} --scenario {s} "
                                    "--episodes 256") for c in evals), (name, s)
    assert {p.name for p in (tmp_path / "out").iterdir()} == {"runs.tgz", "evals.tgz", "logs.tgz"}


def test_checkpoint_sweep_sweeps_nominal_and_each_named_checkpoint(tmp_path):
    """gpu_checkpoint_sweep.sh with `python3` replaced by a recorder: nominal and every
    RUN:STEP get one sweep-push each, on that checkpoint folder; a checkpoint that is not
    there is refused by name before anything runs; with too little time left a sweep is
    not started, and what finished is still packed."""
    bin_dir, log = _python3_recorder(tmp_path)
    run = tmp_path / "a3tg"
    for step in ("000000000100", "000000000200"):
        (run / "checkpoints" / step).mkdir(parents=True)
    (run / "config.json").write_text("{}")
    env = {**os.environ, "PATH": f"{bin_dir}:{os.environ['PATH']}", "WORK": str(tmp_path / "work"),
           "OUT": str(tmp_path / "out"), "JOBS": "2", "FORCES": "300,400"}
    script = os.path.join(REPO, "scripts", "gpu_checkpoint_sweep.sh")

    def sweep(deadline, *items):
        return subprocess.run(["bash", script, str(deadline), *items], cwd=REPO, env=env,
                              capture_output=True, text=True, timeout=60)

    out = sweep(600, f"{run}:000000000200", f"{run}:000000000100")
    assert out.returncode == 0, out.stderr
    calls = sorted(log.read_text().splitlines())
    sweeps = str(tmp_path / "work" / "ckpt_sweep" / "sweeps")
    tail = "--forces 300,400 --episodes 5 --phases 5 --out"
    assert calls == sorted([
        f"-m eval sweep-push {tail} {sweeps}/nominal",
        *(f"-m eval sweep-push --checkpoint {run}/checkpoints/{s} {tail} {sweeps}/a3tg_{s}"
          for s in ("000000000100", "000000000200"))])
    assert {p.name for p in (tmp_path / "out").iterdir()} == {"sweeps.tgz", "logs.tgz"}
    log.unlink()
    out = sweep(600, f"{run}:000000000300")
    assert out.returncode == 2 and f"no checkpoint {run}/checkpoints/000000000300" in out.stderr
    assert not log.exists()
    out = sweep(40, f"{run}:000000000100")  # 40 s: every sweep would start with 20 s left
    assert out.returncode == 0, out.stderr
    assert not log.exists() and "a3tg_000000000100: not started" in out.stdout


@pytest.mark.parametrize("argv, message", [
    (["--force", "0", "--direction", "270"], "--force must be > 0 N, got 0.0"),
    (["--force", "300", "--direction", "270", "--push-step", "-1"], "--push-step must be >= 0, got -1"),
])
def test_trace_push_names_a_bad_flag(argv, message):
    """scripts/trace_push.py refuses a bad flag with its value, before loading anything."""
    out = subprocess.run([sys.executable, os.path.join(REPO, "scripts", "trace_push.py"), *argv], cwd=REPO,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    assert message in out.stderr


def _script_module(name):
    """scripts/<name>.py imported as a module (its pure functions; main() is not run)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, os.path.join(REPO, "scripts", f"{name}.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_gait_bias_by_hand():
    """scripts/gait_bias.py's per-foot means on a made-up plan: a walk along +y (yaw 90
    deg), every left footstep 2 cm further left and 1 cm further ahead (world -x and +y),
    every right one 4 cm to the right, swings +6 ticks on left-support steps, -2 on right;
    the initial stance (footsteps 0, 1) and the padding past num_steps are ignored."""
    mod = _script_module("gait_bias")
    n, s = 8, 10
    left = np.array([j % 2 == 0 for j in range(s)])
    nominal = np.zeros((s, 3))
    nominal[:, 1] = 0.25 * np.arange(s)
    nominal[:, 2] = np.pi / 2  # facing +y: the robot's left is world -x
    plan = nominal.copy()
    plan[2:, 0] += np.where(left[2:], -0.02, 0.04)  # left: 2 cm to its left; right: 4 cm to its right
    plan[2:, 1] += np.where(left[2:], 0.01, 0.0)  # left: 1 cm ahead
    plan[n:] += 5.0  # padding: must not count
    plan[:2] += 3.0  # the initial stance: must not count
    nominal_ss = np.where((np.arange(s) == 0) | (np.arange(s) >= n - 1), 0, 40)  # as a plan's
    plan_ss = np.where(nominal_ss > 0, nominal_ss + np.where(left, 6, -2), 0)
    out = mod.gait_bias(plan, nominal, left, plan_ss, nominal_ss, n)
    # swings: steps 1..6 (step 1, right support, swings; step 7 = n - 1 does not)
    assert out["left"] == {"forward_cm": 1.0, "lateral_cm": 2.0, "footsteps": 3,
                           "swing_change_ticks": 6.0, "swings": 3}
    assert out["right"] == {"forward_cm": 0.0, "lateral_cm": -4.0, "footsteps": 3,
                            "swing_change_ticks": -2.0, "swings": 3}


def test_push_phases_names_the_step_under_way_at_the_push():
    """scripts/push_phases.py: a push loaded at agent step k acts from its first tick, so
    it lands in the plan step the trace records at the end of agent step k - 1."""
    mod = _script_module("push_phases")
    # steps at the end of agent steps 0..5: step 4 until agent step 2 ends, then step 5
    index = np.array([[4], [4], [4], [5], [5], [5]])
    assert mod.footstep_at_push(index, 3) == 4  # step 3's first tick is still in step 4
    assert mod.footstep_at_push(index, 4) == 5


def test_training_outcomes_splits_flat_and_sloped_by_hand():
    """scripts/training_outcomes.py's table on a made-up batch of 5 episodes: flat means a
    slope of exactly zero about both axes (episode 3 tilts about y only, so it is sloped);
    an episode ending with two reasons counts under both; one cut off counts as unfinished."""
    from hrp4_mjx.rl.terminations import REASONS

    mod = _script_module("training_outcomes")
    z = np.zeros(5)
    res = {"slope": np.array([[0, 0], [0, 0], [0.05, 0.01], [0, 0.02], [0, 0]]),
           "success": np.array([1, 0, 0, 1, 0]), "finished": np.array([True, True, True, True, False]),
           "steps": np.array([320, 40, 60, 320, 100]), "interventions": np.array([10, 0, 6, 0, 10]),
           "detect": {"pushes": np.array([2, 1, 0, 1, 0])},
           **{f"reason/{r}": z.copy() for r in REASONS}}
    res["reason/fall"][1] = 1
    res["reason/feet_collision"][[1, 2]] = 1
    out = mod.outcome_table(res)
    assert [out[k]["episodes"] for k in ("all", "flat", "sloped")] == [5, 3, 2]
    assert out["flat"]["successes"] == 1 and out["sloped"]["successes"] == 1
    assert out["flat"]["pushed_episodes"] == 2 and out["sloped"]["pushed_episodes"] == 1
    assert out["flat"]["pushes_per_episode"] == 1.0
    assert out["flat"]["ended_by"]["fall"] == 1 and out["flat"]["ended_by"]["feet_collision"] == 1
    assert out["sloped"]["ended_by"]["feet_collision"] == 1 and out["sloped"]["ended_by"]["fall"] == 0
    assert out["flat"]["unfinished"] == 1 and out["sloped"]["unfinished"] == 0
    assert out["sloped"]["agent_steps_mean"] == 190.0
    assert out["flat"]["acting_step_fraction"] == 20 / 460  # episodes 0, 1, 4
    assert out["sloped"]["acting_step_fraction"] == 6 / 380
    lo, hi = out["flat"]["success_ci95"]
    assert lo < 1 / 3 < hi


def test_training_outcomes_overrides_win_and_a_bad_key_is_named():
    """scripts/training_outcomes.py --set: a profile's variant of a run's env config (the
    flat keys win, everything else is the run's), no items = the config itself, and a
    misspelt key or an out-of-range value is refused by name."""
    from hrp4_mjx.rl.env_config import make_env_config

    mod = _script_module("training_outcomes")
    cfg = make_env_config("approach3_timing", flat_fraction=0.6, act_after_push_window=5, max_agent_steps=320)
    assert mod.with_overrides(cfg, []) is cfg
    new = mod.with_overrides(cfg, ["flat_fraction=1.0", "flat_push_probability=0.04"])
    assert (new.disturbance.flat_fraction, new.disturbance.flat_push_probability) == (1.0, 0.04)
    assert new.action.act_after_push_window == 5 and new.max_agent_steps == 320
    assert new.action == cfg.action and new.observation == cfg.observation
    with pytest.raises(ValueError, match="flat_fractio"):
        mod.with_overrides(cfg, ["flat_fractio=1.0"])
    with pytest.raises(ValueError, match="flat_fraction = 2"):
        mod.with_overrides(cfg, ["flat_fraction=2"])


def test_training_outcomes_refuses_a_bad_sampled_scale(capsys):
    """--sampled S walks the policies' samples at std scale S: S must be > 0, refused by
    name before anything is loaded."""
    mod = _script_module("training_outcomes")
    with pytest.raises(SystemExit):
        mod.main(["agents/approach3", "nominal", "--sampled", "0", "--out", "unused.json"])
    assert "--sampled must be > 0, got 0.0" in capsys.readouterr().err


@pytest.mark.parametrize("profile", sorted(glob.glob(os.path.join(REPO, "scripts", "train_profile_*.txt"))),
                         ids=os.path.basename)
def test_training_profile_builds_its_configs(profile):
    """Every scripts/train_profile_*.txt is what gpu_train_chain.sh passes as --set items:
    each line a TrainConfig or EnvConfig key (as `python -m train` splits them), and the
    values build a valid TrainConfig and EnvConfig under a step-timing preset (a bad key or
    value would fail only on the GPU machine, after the install)."""
    from hrp4_mjx.rl.env_config import FIELD_SECTION
    from train import __main__ as train_cli

    with open(profile) as f:
        items = [line.strip() for line in f if line.strip() and not line.startswith("#")]
    assert items
    cfg = train_cli.train_config("approach3_timing", items)
    env_kw = dict(cfg.env_overrides)
    env_cfg = cfg.env_config()
    for key, value in env_kw.items():  # every override reached its sub-config
        section = FIELD_SECTION[key]
        sub = env_cfg if section is None else getattr(env_cfg, section)
        assert getattr(sub, key) == value, key


def test_window_agent_script_sets_the_window_and_keeps_the_parameters(tmp_path):
    """scripts/window_agent.py copies an agent with act_after_push_window set: its env
    config has the window, its parameters are the source's; a bad window is named, and an
    existing folder and a folder without checkpoints are refused."""
    import json

    import jax

    from hrp4_mjx.rl.training import load_networks

    script = _script_module("window_agent")
    src = os.path.join(REPO, "agents", "approach3_timing_push")
    out = script.window_agent(src, str(tmp_path / "w5"), 5)
    with open(os.path.join(out, "config.json")) as f:
        saved = json.load(f)
    assert saved["windowed_from"] == os.path.normpath(src)
    cfg, _, params, step = load_networks(out)
    src_cfg, _, src_params, src_step = load_networks(src)
    assert cfg.action.act_after_push_window == 5 and src_cfg.action.act_after_push_window == 0
    assert step == src_step
    for a, b in zip(jax.tree_util.tree_leaves(params), jax.tree_util.tree_leaves(src_params), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    with pytest.raises(SystemExit, match="window -1: .*act_after_push_window = -1: must be an int >= 0"):
        script.window_agent(src, str(tmp_path / "bad"), -1)
    assert not (tmp_path / "bad").exists()
    with pytest.raises(SystemExit, match="exists: choose a new folder"):
        script.window_agent(src, out, 5)
    with pytest.raises(SystemExit, match="not a run or agent folder"):
        script.window_agent(str(tmp_path), str(tmp_path / "none"), 5)
    # a wider bound: the same parameters, the bound replaced, the source's recorded
    wide = script.window_agent(src, str(tmp_path / "w20_b004"), 20, 0.04)
    wide_cfg, _, wide_params, _ = load_networks(wide)
    assert wide_cfg.action.action_bound == 0.04 and wide_cfg.action.act_after_push_window == 20
    with open(os.path.join(wide, "config.json")) as f:
        assert json.load(f)["action_bound_from"] == src_cfg.action.action_bound == 0.02
    leaves = jax.tree_util.tree_leaves
    for a, b in zip(leaves(wide_params), leaves(src_params), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    with pytest.raises(SystemExit, match="window 20, bound -0.01: .*action_bound = -0.01"):
        script.window_agent(src, str(tmp_path / "bad_bound"), 20, -0.01)
    assert not (tmp_path / "bad_bound").exists()
    # the observer's window: the residual gate of that kind, held N steps, no privileged
    # window; every observer setting written out; the gate is the agent's in evaluations
    from hrp4_mjx.harness import evaluate

    seen = script.main([src, str(tmp_path / "f20"), "20", "0.04", "--observer", "force", "--anti-collision"])
    seen_cfg, _, seen_params, _ = load_networks(seen)
    rc = seen_cfg.residual
    assert (rc.residual_gate, rc.residual_kind, rc.residual_hold) == (True, "force", 20)
    assert seen_cfg.action.act_after_push_window == 0 and seen_cfg.action.action_bound == 0.04
    assert seen_cfg.action.anti_collision and not wide_cfg.action.anti_collision
    with open(os.path.join(seen, "config.json")) as f:
        saved = json.load(f)
    assert saved["observer_window"] == "force" and saved["env"]["residual"]["force_threshold"] == 2.0
    for a, b in zip(leaves(seen_params), leaves(src_params), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    agent = evaluate.load_agent(seen)
    for cfg_of in (evaluate.sweep_env_config(agent, "straight"), evaluate.scenario_env_config(agent, "sim3")):
        assert (cfg_of.residual.residual_gate, cfg_of.residual.residual_hold) == (True, 20)
    assert not evaluate.sweep_env_config(evaluate.load_agent(src), "straight").residual.residual_gate
    with pytest.raises(SystemExit, match="window 20, observer 'momentum': .*residual_kind"):
        script.main([src, str(tmp_path / "bad_kind"), "20", "--observer", "momentum"])
    with pytest.raises(SystemExit, match="N must be >= 1 with --observer"):
        script.main([src, str(tmp_path / "zero"), "0", "--observer", "force"])


def test_mirror_agent_script_switches_the_mirror_on_when_loaded(tmp_path):
    """scripts/mirror_agent.py copies an agent with mirror_symmetric set, and load_networks
    builds the policy its config.json names: the same parameters act mirror-symmetrically
    in the copy only; a second mirroring and a folder without checkpoints are refused."""
    import json

    import jax

    from hrp4_mjx.rl import mirror
    from hrp4_mjx.rl.observation import observation_layout
    from hrp4_mjx.rl.training import load_networks

    script = _script_module("mirror_agent")
    src = os.path.join(REPO, "agents", "approach3_timing")
    out = script.mirror_agent(src, str(tmp_path / "sym"))
    with open(os.path.join(out, "config.json")) as f:
        saved = json.load(f)
    assert saved["train"]["mirror_symmetric"] is True and saved["mirrored_from"] == os.path.normpath(src)
    with pytest.raises(SystemExit, match="mirror-symmetric already"):
        script.mirror_agent(out, str(tmp_path / "again"))
    with pytest.raises(SystemExit, match="not a run or agent folder"):
        script.mirror_agent(str(tmp_path), str(tmp_path / "none"))
    cfg, plain, params, _ = load_networks(src)
    _, sym, params_sym, _ = load_networks(out)
    index, sign = mirror.observation_mirror(observation_layout(cfg))
    obs = jax.random.normal(jax.random.PRNGKey(0), (8, len(index))) * 0.1
    apply = lambda n, p, o: n.policy_network.apply(p[0], p[1], o)
    psign = mirror.distribution_mirror(cfg)
    mobs = obs[:, index] * sign
    np.testing.assert_allclose(apply(sym, params_sym, mobs), psign * apply(sym, params_sym, obs), atol=1e-5)
    np.testing.assert_allclose(apply(sym, params_sym, obs),
                               0.5 * (apply(plain, params, obs) + psign * apply(plain, params, mobs)),
                               atol=1e-6)


def test_gate_forced_push_forces_the_gate_and_refuses_a_policy_without_one(tmp_path, monkeypatch, capsys):
    """scripts/gate_forced_push.py hands the push sweep the hybrid with only its gate entry
    replaced (open: +1, shut: -1; the env opens it where > 0) on the reference
    observations, under a name that says so; a policy without a gate is refused."""
    from hrp4_mjx.harness import evaluate

    script = _script_module("gate_forced_push")
    agent_dir = os.path.join(REPO, "agents", "hybrid_timing_mirror")
    obs = np.load(os.path.join(agent_dir, evaluate.REFERENCE_ACTIONS))["obs"][:16]
    seen = {}

    def fake_sweep(agent, forces, episodes, phases):
        seen[agent.name] = np.asarray(agent.act(obs, None))
        return {"agent": agent.name, "limits": {}, "table": [], "kind": "push", "unit": "N"}
    monkeypatch.setattr(evaluate, "sweep_push", fake_sweep)
    monkeypatch.setattr("hrp4_mjx.harness.plots.plot_sweep_polygon", lambda *a, **k: None)
    loaded = evaluate.load_agent(agent_dir)
    plain = np.asarray(loaded.act(obs, None))
    assert (plain[:, -1] < 0).any()  # the stored states include shut gates
    for gate, value in (("open", 1.0), ("shut", -1.0)):
        assert script.main(["--checkpoint", agent_dir, "--gate", gate, "--out", str(tmp_path / gate)]) == 0
        forced = seen[f"{loaded.name}+gate_{gate}"]
        np.testing.assert_array_equal(forced[:, -1], value)
        np.testing.assert_array_equal(forced[:, :-1], plain[:, :-1])
    assert script.main(["--checkpoint", os.path.join(REPO, "agents", "approach3"), "--gate", "open",
                        "--out", str(tmp_path / "a3")]) == 2
    assert "has no gate" in capsys.readouterr().err


def test_post_push_actions_by_hand():
    """scripts/post_push_actions.py's comparison on made-up sequences: 2 directions x 2
    episodes, pushes at agent steps 1 and 2, the 2 steps after each compared."""
    mod = _script_module("post_push_actions")
    agent = np.zeros((4, 6, 4), np.float32)
    oracle = np.zeros((4, 6, 4), np.float32)
    push = np.array([1, 2, 1, 2])
    # episode 0: the rescue saturates dx (+1) on both steps after the push, the agent +0.5
    oracle[0, 2:4, 0] = 1.0
    agent[0, 2:4, 0] = 0.5
    # episode 1: the rescue moves dy -0.4 on steps 3-4, the agent +0.2 (the other sign)
    oracle[1, 3:5, 1] = -0.4
    agent[1, 3:5, 1] = 0.2
    # the step before the window and the step after it must not count
    agent[0, 1, 0] = agent[0, 4, 0] = 9.0
    timing = {"dx": 0, "dy": 1, "dtheta": 2, "timing": 3}
    entries = mod.shared_entries(timing, timing)
    out = mod.compare(agent, oracle, push, np.array([0, 0, 90, 90]),
                      agent_success=np.array([False, True, False, False]),
                      oracle_success=np.array([True, True, False, True]), steps=2, entries=entries)
    assert (out["agent_successes"], out["oracle_successes"], out["missed_rescues"]) == (1, 3, 2)
    r0 = out["by_direction"]["0"]
    assert (r0["agent_successes"], r0["oracle_successes"], r0["missed_rescues"]) == (1, 2, 1)
    missed = r0["missed"]  # episode 0 only: 2 steps
    assert missed["dx"]["agent_mean"] == pytest.approx(0.5)
    assert missed["dx"]["oracle_saturated"] == 1.0 and missed["dx"]["agent_saturated"] == 0.0
    assert missed["dx"]["same_sign"] == 1.0 and missed["dy"]["same_sign"] is None
    every = r0["all"]  # episodes 0 and 1: 4 entries each
    assert every["dx"]["oracle_saturated"] == 0.5
    assert every["dy"]["oracle_mean"] == pytest.approx(-0.2) and every["dy"]["same_sign"] == 0.0
    assert out["by_direction"]["90"]["missed_rescues"] == 1
    assert list(missed) == ["dx", "dy", "dtheta", "timing"]
    # a learned-xi agent beside a timing search: entry 3 is xi there and timing here, so
    # only the displacement is compared; a hybrid's gate (last) is left out the same way
    xi_gate = {"dx": 0, "dy": 1, "dtheta": 2, "xi": 3, "gate": 4}
    assert mod.shared_entries(xi_gate, timing) == {"dx": (0, 0), "dy": (1, 1), "dtheta": (2, 2)}
    hybrid_timing = {"dx": 0, "dy": 1, "dtheta": 2, "timing": 3, "gate": 4}
    assert mod.shared_entries(hybrid_timing, timing)["timing"] == (3, 3)
    # the agent's timing in column 4 (after a learned xi) is read from there, not column 3
    agent5 = np.concatenate([np.full((4, 6, 1), 7.0, np.float32), agent], axis=-1)[..., [1, 2, 3, 0, 4]]
    xi_timing = {"dx": 0, "dy": 1, "dtheta": 2, "xi": 3, "timing": 4}
    shifted = mod.compare(agent5, oracle, push, np.array([0, 0, 90, 90]),
                          np.array([False, True, False, False]), np.array([True, True, False, True]),
                          steps=2, entries=mod.shared_entries(xi_timing, timing))
    assert shifted["by_direction"]["0"] == out["by_direction"]["0"]
    with pytest.raises(ValueError, match="fewer than 5 steps"):
        mod.compare(agent, oracle, push, np.zeros(4), np.zeros(4), np.zeros(4), steps=5, entries=entries)
    with pytest.raises(ValueError, match="steps must be >= 1"):
        mod.compare(agent, oracle, push, np.zeros(4), np.zeros(4), np.zeros(4), steps=0, entries=entries)
    with pytest.raises(ValueError, match="share no entry"):
        mod.compare(agent, oracle, push, np.zeros(4), np.zeros(4), np.zeros(4), steps=2, entries={})


def test_push_detector_peaks_by_hand():
    """scripts/push_detector.py's bookkeeping on made-up traces: 2 episodes x 6 agent steps
    x 2 ticks; the quiet maximum before a push, the peak on the push's step and the next,
    Sim 3's steps away from pushes (not the fall of a failed episode)."""
    mod = _script_module("push_detector")
    r = np.zeros((2, 6, 2))
    flag = np.zeros((2, 6, 2), bool)
    live = np.ones((2, 6), bool)
    r[0, 0, 0] = 50.0  # before SKIP: left out
    r[0, 2, 1] = -1.5  # quiet, before the push (|r| counts)
    r[0, 4, 0], flag[0, 4, 0] = 7.0, True  # the push's step
    r[0, 5, 1] = 9.0  # 2 steps after the push at step 3: outside its answer
    r[1, 3, 0] = 2.0  # no push: quiet everywhere from SKIP
    live[1, 5] = False
    r[1, 5, 0] = 99.0  # not live
    out = mod.push_peaks(r, flag, live, np.array([3, -1]))
    np.testing.assert_allclose(out["quiet_max"], [1.5, 2.0])
    np.testing.assert_allclose(out["push_peak"], [7.0, 0.0])
    np.testing.assert_array_equal(out["push_flagged"], [True, False])
    # Sim 3: episode 0 pushed on step 2 (steps 2-3 are the push's), episode 1 failed at
    # length 5 (its last 3 steps, 2-4, are the fall)
    push_active = np.zeros((2, 6, 2), bool)
    push_active[0, 2, 1] = True
    r2 = np.zeros((2, 6, 2))
    r2[0, 2, 1], r2[0, 3, 0], r2[0, 4, 1] = 6.0, 5.0, 1.0
    r2[1, 2, 0], r2[1, 4, 0] = 0.5, 8.0
    flag2 = r2 > 3.0
    aw = mod.away_from_pushes(r2, flag2, live, push_active, np.array([1.0, 0.0]))
    np.testing.assert_allclose(aw["quiet_max"], [1.0, 0.0])
    np.testing.assert_array_equal(aw["quiet_flagged"], [False, False])
    np.testing.assert_allclose(aw["push_peaks"], [6.0])
