"""End-to-end PPO on the CPU: tiny runs (a few hundred agent steps) that exercise the run
folder, checkpoints, resume and the policy loader, for the standard and the hybrid head.
Slow by nature (each ppo.train compiles the env step twice): one run per head, shared."""

import csv
import dataclasses
import importlib.util
import json
import os
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hrp4_mjx.rl import training
from hrp4_mjx.rl.env_config import env_config_from_dict, make_env_config

TINY = dict(num_envs=4, batch_size=4, num_minibatches=2, unroll_length=5, num_updates_per_batch=1,
            num_evals=3, num_eval_envs=2)


def _cfg(preset, steps, **kw):
    return training.TrainConfig(preset=preset, num_timesteps=steps,
                                env_overrides=(("disturbances", False), ("max_agent_steps", 60)),
                                **{**TINY, **kw})


@pytest.fixture(scope="module")
def standard_run(tmp_path_factory):
    run = str(tmp_path_factory.mktemp("a3"))
    make_policy, params, summary = training.train(_cfg("approach3", 200), run, progress=True)
    return run, make_policy, params, summary


def test_run_folder_and_checkpoints(standard_run):
    run, _, _, summary = standard_run
    with open(os.path.join(run, "config.json")) as f:
        cfg = json.load(f)
    # the env config nested by sub-config
    assert cfg["train"]["preset"] == "approach3" and cfg["env"]["action"]["xi"] == 0.9
    assert cfg["env"]["disturbance"]["disturbances"] is False and cfg["env"]["max_agent_steps"] == 60
    assert env_config_from_dict(cfg["env"]) == _cfg("approach3", 200).env_config()
    ckpts = sorted(os.listdir(os.path.join(run, "checkpoints")))
    assert len(ckpts) >= 2 and all(c.isdigit() for c in ckpts)
    assert int(ckpts[-1]) >= 200
    with open(os.path.join(run, "metrics.csv")) as f:
        rows = f.read().splitlines()
    assert rows[0].startswith("step,") and len(rows) >= 3
    assert "eval/episode_reward/state" in rows[0] and "eval/episode_termination/fall" in rows[0]
    assert os.path.isdir(os.path.join(run, "tb")) and os.listdir(os.path.join(run, "tb"))
    assert summary["steps_per_s"] > 0 and "eval/episode_reward" in summary["final_eval"]
    # the training envs' own episode statistics, through brax's episode logger
    with open(os.path.join(run, "train_metrics.csv")) as f:
        train_rows = list(csv.DictReader(f))
    assert train_rows and "episode/sps" in train_rows[0]
    assert "episode/sps" in summary["final_training_episodes"]


def test_an_earlier_checkpoint_folder_loads_that_checkpoint(standard_run, tmp_path):
    """RUN/checkpoints/<step> names one checkpoint of a run (a sweep over a run's
    checkpoints picks an earlier one than the newest): load_networks and load_agent read
    that one, and the agent is named after the run and that step."""
    from brax.training import checkpoint as brax_checkpoint

    from hrp4_mjx.harness import evaluate

    run = standard_run[0]
    steps = sorted(int(c) for c in os.listdir(os.path.join(run, "checkpoints")))
    first = os.path.join(run, "checkpoints", f"{steps[0]:012d}")
    assert training.resolve_checkpoint(run) == (os.path.abspath(run), training.latest_checkpoint(run)[0],
                                                steps[-1])
    assert training.resolve_checkpoint(first) == (os.path.abspath(run), os.path.abspath(first), steps[0])
    _, _, params, step = training.load_networks(first)
    _, _, newest, newest_step = training.load_networks(run)
    assert (step, newest_step) == (steps[0], steps[-1])
    for a, b in zip(jax.tree_util.tree_leaves(params), jax.tree_util.tree_leaves(brax_checkpoint.load(first)),
                    strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # not the newest: training moved the normaliser's statistics on
    assert int(np.asarray(params[0].count)) < int(np.asarray(newest[0].count))
    assert evaluate.load_agent(first).name == f"{os.path.basename(run)}@{steps[0]}"
    # a checkpoint folder outside a run, and a folder with no checkpoint, are named
    loose = tmp_path / "checkpoints" / "000000000200"
    loose.mkdir(parents=True)
    with pytest.raises(ValueError, match="has no config.json"):
        training.resolve_checkpoint(str(loose))
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no checkpoint under .*empty/checkpoints"):
        training.resolve_checkpoint(str(tmp_path / "empty"))


def test_csv_rows_with_new_columns_keep_every_value(tmp_path):
    path = str(tmp_path / "m.csv")
    training.append_csv_row(path, {"step": 1, "episode/sps": 5.0})
    training.append_csv_row(path, {"step": 2, "episode/level": 7.0, "episode/sps": 6.0})
    training.append_csv_row(path, {"episode/sps": 8.0, "step": 3})  # another column order
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["step"] for r in rows] == ["1", "2", "3"]
    assert [r["episode/sps"] for r in rows] == ["5.0", "6.0", "8.0"]
    assert [r["episode/level"] for r in rows] == ["", "7.0", ""]
    assert training.last_training_level(str(tmp_path)) is None  # not train_metrics.csv
    os.replace(path, str(tmp_path / "train_metrics.csv"))
    assert training.last_training_level(str(tmp_path)) == 7
    with open(tmp_path / "train_metrics.csv", "a") as f:
        f.write("4,5.0,oops\n")  # a garbled line: a non-numeric level
    assert training.last_training_level(str(tmp_path)) == 7
    training.append_csv_row(str(tmp_path / "train_metrics.csv"), {"step": 5, "new": 1.0})
    with open(tmp_path / "train_metrics.csv", newline="") as f:
        assert list(csv.DictReader(f))[-1]["new"] == "1.0"


def test_load_networks_reads_nested_and_flat_config_json(tmp_path):
    """config.json's env config nested (train() writes it so) or flat (run folders written
    before the sub-configs): load_networks rebuilds the same config and networks. One
    checkpoint of freshly initialised networks, no PPO."""
    import dataclasses
    import shutil

    from brax.training.acme import running_statistics, specs
    from brax.training.agents.ppo import networks as ppo_networks

    from hrp4_mjx.rl.env import FootstepEnv

    want = make_env_config("hybrid", xi=0.5, frame_stack=2, training_plans=("spot",))
    sizes = FootstepEnv.sizes_only(want)
    assert sizes == {"observation_size": 54, "action_size": 4}
    nets = training.network_factory(want)(sizes["observation_size"], sizes["action_size"],
                                          preprocess_observations_fn=running_statistics.normalize)
    key = jax.random.PRNGKey(3)
    params = (running_statistics.init_state(specs.Array((sizes["observation_size"],), jnp.float32)),
              nets.policy_network.init(key), nets.value_network.init(key))
    first = tmp_path / "first"
    training.save_checkpoint(str(first / "checkpoints"), 7, params)
    forms = {
        "nested": json.loads(json.dumps(dataclasses.asdict(want))),
        "flat": json.loads(json.dumps(want.flat())),
        "small_flat": {"robot": "hrp4", "xi": 0.5, "gate": True, "frame_stack": 2,
                       "training_plans": ["spot"]},
        "small_nested": {"action": {"xi": 0.5, "gate": True}, "observation": {"frame_stack": 2},
                         "levels": {"training_plans": ["spot"]}},
    }
    obs = jax.random.normal(jax.random.PRNGKey(4), (3, sizes["observation_size"]))
    actions = {}
    for name, env in forms.items():
        run = tmp_path / name
        if not run.exists():
            shutil.copytree(first, run)
        with open(run / "config.json", "w") as f:
            json.dump({"train": {"preset": "hybrid", "normalize_observations": True}, "env": env}, f)
        env_cfg, networks, restored, step = training.load_networks(str(run))
        assert env_cfg == want and step == 7, name
        policy = ppo_networks.make_inference_fn(networks)(restored, deterministic=True)
        actions[name] = np.asarray(policy(obs, key)[0])
        assert actions[name].shape == (3, 4)
    for name in forms:
        np.testing.assert_array_equal(actions[name], actions["nested"])


def test_resume_starts_training_envs_at_the_logged_level(tmp_path, monkeypatch):
    """The env handed to PPO for training starts at the last logged level, the evaluation
    env at the config's start_level (no PPO is run: _run_ppo is intercepted)."""
    run = tmp_path / "run"
    os.makedirs(run / "checkpoints" / f"{100:012d}")
    with open(run / "config.json", "w") as f:
        json.dump({"train": {"preset": "approach3"}}, f)
    training.append_csv_row(str(run / "train_metrics.csv"), {"step": 50, "episode/level": 12.5})
    training.append_csv_row(str(run / "train_metrics.csv"), {"step": 90, "episode/sps": 3.0})
    seen = {}

    class Stop(Exception):
        pass

    def fake_run_ppo(cfg, env, eval_env, *args):
        seen.update(train=env.cfg.levels.start_level, eval=eval_env.cfg.levels.start_level)
        raise Stop

    monkeypatch.setattr(training, "_run_ppo", fake_run_ppo)
    with pytest.raises(Stop):
        training.train(_cfg("approach3", 400), str(run), resume=True, progress=False)
    assert seen == {"train": 13, "eval": 20}  # 12.5 rounds half up; start_level 20


def test_restored_policy_acts_like_the_trained_one(standard_run, monkeypatch):
    run, make_policy, params, _ = standard_run
    # a relative run folder works too (orbax itself restores only absolute paths)
    monkeypatch.chdir(os.path.dirname(run))
    policy, restored = training.load_policy(os.path.basename(run), deterministic=True)
    trained = make_policy(params, deterministic=True)
    obs = jax.random.normal(jax.random.PRNGKey(0), (5, 27))
    a1, _ = trained(obs, jax.random.PRNGKey(1))
    a2, _ = policy(obs, jax.random.PRNGKey(2))
    np.testing.assert_allclose(np.asarray(a1), np.asarray(a2), atol=1e-6)
    # the policy's action layer has no bias (report / seed code)
    last = params[1]["params"]
    names = sorted(last)
    assert "bias" not in last[names[-1]]


def test_resume_continues_from_the_saved_step(standard_run, tmp_path):
    run, _, params, _ = standard_run
    import shutil

    copy = str(tmp_path / "resumed")
    shutil.copytree(run, copy)
    saved = max(int(c) for c in os.listdir(os.path.join(copy, "checkpoints")))
    # the run "reached" level 37.4 by its last logged training episodes: the resumed
    # training envs restart there, not at start_level (20)
    path = os.path.join(copy, "train_metrics.csv")
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    assert rows
    rows[-1]["episode/level"] = "37.4"  # a tiny run may have logged no ended episode yet
    os.remove(path)
    for row in rows:
        training.append_csv_row(path, row)
    assert training.last_training_level(copy) == 37
    logged = len(rows)
    _, resumed_params, summary = training.train(_cfg("approach3", saved + 200), copy, resume=True,
                                                progress=True)
    assert summary["resumed_from_step"] == saved
    assert summary["resumed_training_level"] == 37
    with open(path, newline="") as f:
        new_levels = [float(r.get("episode/level") or "nan") for r in list(csv.DictReader(f))[logged:]]
    # episodes that ended after the resume started at 37 (a level moves by at most one
    # per level_up_experience episodes; NaN rows are windows where no episode ended)
    ended = [v for v in new_levels if np.isfinite(v) and v > 0]
    assert all(abs(v - 37) <= 1 for v in ended), new_levels
    steps = sorted(int(c) for c in os.listdir(os.path.join(copy, "checkpoints")))
    assert steps[-1] >= saved + 200 and steps[0] == 0
    # training went on from the checkpoint's normaliser state (its count kept growing)
    assert int(np.asarray(resumed_params[0].count)) > int(np.asarray(params[0].count))
    with pytest.raises(ValueError, match="no checkpoint"):
        training.train(_cfg("approach3", 100), str(tmp_path / "empty"), resume=True)
    assert training.last_training_level(str(tmp_path / "empty")) is None


def test_hybrid_head_trains_and_checkpoints(standard_run, tmp_path):
    """A hybrid started from the standard run (--init-from, the gate's base rate in a bias):
    its first checkpoint is the standard agent plus the gate, and it trains and reloads."""
    run = str(tmp_path / "hybrid")
    cfg = _cfg("hybrid", 200, action_layer_bias=True, init_gate_logit=2.0, init_from=standard_run[0])
    make_policy, params, summary = training.train(cfg, run, progress=False)
    src_step = training.latest_checkpoint(standard_run[0])[1]
    assert summary["initialised_from"] == {"path": os.path.abspath(standard_run[0]), "step": src_step}
    with open(os.path.join(run, "config.json")) as f:
        assert json.load(f)["train"]["init_from"] == standard_run[0]
    # the step-0 checkpoint (saved before any update) holds the converted parameters
    from brax.training import checkpoint as brax_checkpoint

    first = brax_checkpoint.load(os.path.join(run, "checkpoints", f"{0:012d}"))
    src = brax_checkpoint.load(training.latest_checkpoint(standard_run[0])[0])
    last_src, last_dst = src[1]["params"]["hidden_2"], first[1]["params"]["hidden_2"]
    np.testing.assert_array_equal(np.asarray(last_dst["kernel"])[:, :6], np.asarray(last_src["kernel"]))
    assert not np.asarray(last_dst["kernel"])[:, 6].any()
    np.testing.assert_array_equal(np.asarray(last_dst["bias"]), [0, 0, 0, 0, 0, 0, 2.0])
    for a, b in zip(jax.tree_util.tree_leaves(src[2]), jax.tree_util.tree_leaves(first[2]), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))  # the value network
    policy, _ = training.load_policy(run, deterministic=True)  # reads action_layer_bias back
    obs = jnp.zeros((3, 27))
    action, _ = policy(obs, jax.random.PRNGKey(0))
    assert action.shape == (3, 4)  # dx, dy, dtheta, gate
    assert set(np.unique(np.asarray(action[:, -1]))) <= {-1.0, 1.0}  # the deterministic gate
    trained, _ = make_policy(params, deterministic=True)(obs, jax.random.PRNGKey(0))
    np.testing.assert_allclose(np.asarray(trained), np.asarray(action), atol=1e-6)


def test_gated_policy_loss_leaves_the_policy_where_no_gate_opens(tmp_path):
    """policy_loss_on_gated_steps with the push window and no pushes: the env never applies
    the action, so the policy's loss and its gradient are 0 and its parameters end exactly
    where they began (brax's loss would move them: its entropy bonus alone does), while
    the value network and the normaliser learn. The mask stays out of the logs; the
    per-episode gate count (episode/gate_open) is logged and 0."""
    from brax.training import checkpoint as brax_checkpoint

    run = str(tmp_path / "gated")
    cfg = training.TrainConfig(preset="approach3", num_timesteps=200, policy_loss_on_gated_steps=True,
                               env_overrides=(("disturbances", False), ("max_agent_steps", 60),
                                              ("act_after_push_window", 5)), **TINY)
    training.train(cfg, run, progress=False)
    ckpts = sorted(os.listdir(os.path.join(run, "checkpoints")))
    first = brax_checkpoint.load(os.path.join(run, "checkpoints", ckpts[0]))
    last = brax_checkpoint.load(os.path.join(run, "checkpoints", ckpts[-1]))
    assert int(ckpts[-1]) >= 200
    for a, b in zip(jax.tree_util.tree_leaves(first[1]), jax.tree_util.tree_leaves(last[1]), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))  # the policy
    value_pairs = zip(jax.tree_util.tree_leaves(first[2]), jax.tree_util.tree_leaves(last[2]), strict=True)
    assert any(np.any(np.asarray(a) != np.asarray(b)) for a, b in value_pairs)  # the value network
    with open(os.path.join(run, "train_metrics.csv")) as f:
        rows = list(csv.DictReader(f))
    assert rows and "episode/gate_open" in rows[0] and "episode/policy_loss_mask" not in rows[0]
    assert all(float(r["episode/gate_open"]) == 0.0 for r in rows if r["episode/gate_open"])


def test_init_from_warns_when_the_mirror_setting_differs(capsys):
    """A source trained without the mirror, into a mirror-symmetric run: the weights carry
    over but the policy does not, and init_params_from says so; the same setting is quiet."""
    agent = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                         "agents", "approach3")
    for mirror in (True, False):
        cfg = training.TrainConfig(preset="approach3", env_overrides=(("frame_stack", 4),),
                                   mirror_symmetric=mirror, init_from=agent)
        training.init_params_from(agent, cfg, cfg.env_config())
        err = capsys.readouterr().err
        assert ("mirror_symmetric differs (False there, True here)" in err) == mirror, err


def test_init_from_a_shipped_agent_keeps_its_outputs_and_refuses_mismatches():
    """The shipped standard agent into the hybrid with the same action: on any observation
    the hybrid's Gaussian parameters and value are the agent's, and p(act) is
    sigmoid(init_gate_logit); an observation or action that does not match is refused."""
    agent = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                         "agents", "approach3_timing_mix")
    cfg = training.TrainConfig(preset="hybrid_timing", env_overrides=(("frame_stack", 4),),
                               action_layer_bias=True, init_gate_logit=1.5, init_from=agent)
    env_cfg = cfg.env_config()
    params, step = training.init_params_from(agent, cfg, env_cfg)
    src_cfg, src_nets, src_params, src_step = training.load_networks(agent)
    assert step == src_step
    from brax.training.acme import running_statistics

    from hrp4_mjx.rl.env import FootstepEnv

    sizes = FootstepEnv.sizes_only(env_cfg)
    nets = training.network_factory(env_cfg, action_layer_bias=True)(
        sizes["observation_size"], sizes["action_size"],
        preprocess_observations_fn=running_statistics.normalize)
    obs = jnp.asarray(np.random.default_rng(0).normal(size=(32, sizes["observation_size"])), jnp.float32)
    want = np.asarray(src_nets.policy_network.apply(src_params[0], src_params[1], obs))
    got = np.asarray(nets.policy_network.apply(params[0], params[1], obs))
    n2 = want.shape[1]
    assert got.shape == (32, n2 + 1) and np.abs(want).max() > 1e-2
    np.testing.assert_allclose(got[:, :n2], want, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(got[:, n2], 1.5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(nets.value_network.apply(params[0], params[2], obs)),
                               np.asarray(src_nets.value_network.apply(src_params[0], src_params[2], obs)),
                               rtol=1e-6, atol=1e-6)
    with pytest.raises(ValueError, match="observation has .* entries and this run's"):
        training.init_params_from(agent, dataclasses.replace(cfg, env_overrides=()),
                                  make_env_config("hybrid_timing"))
    with pytest.raises(ValueError, match="continuous action has 4 entries and this run's 5"):
        training.init_params_from(agent, cfg, make_env_config("hybrid_timing", frame_stack=4, learn_xi=True,
                                                              xi_min=0.0, xi_max=1.0))
    with pytest.raises(ValueError, match="init_gate_logit = 1.5: .* action_layer_bias=True"):
        dataclasses.replace(cfg, action_layer_bias=False)
    with pytest.raises(ValueError, match="cannot load its newest checkpoint"):
        training.init_params_from(os.path.dirname(agent), cfg, env_cfg)


@pytest.mark.parametrize("agent_name, preset, kept_columns", [
    ("approach3_timing_mix", "approach3", [0, 1, 2, 4, 5, 6]),  # timing: loc 3, scale 7
    ("hybrid_timing", "hybrid", [0, 1, 2, 4, 5, 6, 8]),  # and the gate's logit, 8 -> 6
])
def test_init_from_a_timing_agent_into_its_preset_drops_the_timing_exactly(agent_name, preset, kept_columns):
    """A shipped step-timing agent into the report's preset: on observations drawn
    from the agent's own statistics, with the timing entries at 0 (what approach 3 sees:
    it never changes a swing), the new policy's dx, dy, dtheta loc and scale (and the
    hybrid's gate logit) and its value equal the agent's; the timing entries did matter
    to the agent (so dropping them without folding their normalised zero into the biases
    would fail this)."""
    from brax.training.acme import running_statistics

    from hrp4_mjx.rl.env import FootstepEnv
    from hrp4_mjx.rl.observation import observation_layout

    agent = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "agents", agent_name)
    gated = preset == "hybrid"
    cfg = training.TrainConfig(preset=preset, env_overrides=(("frame_stack", 4),), init_from=agent,
                               action_layer_bias=gated)
    env_cfg = cfg.env_config()
    params, _ = training.init_params_from(agent, cfg, env_cfg)
    src_cfg, src_nets, src_params, _ = training.load_networks(agent)
    src_layout, dst_layout = observation_layout(src_cfg), observation_layout(env_cfg)
    assert (src_layout.size, dst_layout.size) == (116, 108)
    mean, std = np.asarray(src_params[0].mean), np.asarray(src_params[0].std)
    obs = (mean + std * np.random.default_rng(0).normal(size=(32, src_layout.size))).astype(np.float32)
    timing = np.zeros(src_layout.size, bool)
    for frame in range(4):
        timing[src_layout.slice("step_timing", frame)] = True
    obs[:, timing] = 0.0
    np.testing.assert_array_equal(np.asarray(params[0].mean), mean[~timing])
    sizes = FootstepEnv.sizes_only(env_cfg)
    nets = training.network_factory(env_cfg, action_layer_bias=gated)(
        sizes["observation_size"], sizes["action_size"],
        preprocess_observations_fn=running_statistics.normalize)
    want = np.asarray(src_nets.policy_network.apply(src_params[0], src_params[1], jnp.asarray(obs)))
    got = np.asarray(nets.policy_network.apply(params[0], params[1], jnp.asarray(obs[:, ~timing])))
    assert got.shape == (32, len(kept_columns))
    np.testing.assert_allclose(got, want[:, kept_columns], rtol=1e-5, atol=1e-5)
    value = np.asarray(nets.value_network.apply(params[0], params[2], jnp.asarray(obs[:, ~timing])))
    np.testing.assert_allclose(value, np.asarray(src_nets.value_network.apply(src_params[0], src_params[2],
                                                                              jnp.asarray(obs))),
                               rtol=1e-5, atol=1e-5)
    moved = obs.copy()
    moved[:, timing] = 0.1
    assert np.abs(np.asarray(src_nets.value_network.apply(src_params[0], src_params[2], jnp.asarray(moved)))
                  - value).max() > 0.1
    if gated:
        return
    # dropping the timing leaves dx, dy, dtheta: a learned xi in its place is refused
    with pytest.raises(ValueError, match=r"'timing'\] there, \['dx', 'dy', 'dtheta', 'xi'\] here"):
        training.init_params_from(agent, dataclasses.replace(cfg, preset="approach3_learned_xi"),
                                  make_env_config("approach3_learned_xi", frame_stack=4))


@pytest.mark.parametrize("preset", ["approach3_timing", "approach3"])
def test_init_from_into_a_run_with_the_floor_tilt_starts_as_the_source(preset):
    """A shipped agent (no floor tilt) into a run that observes it (and, for approach3,
    without the timing): the new entries get zero weights, so on any observation,
    whatever its tilt entries, the policy and value are the source's; their normaliser
    statistics start at mean 0, std FLOOR_TILT_PRIOR_STD, the others are copied."""
    from brax.training.acme import running_statistics

    from hrp4_mjx.rl.env import FootstepEnv
    from hrp4_mjx.rl.observation import observation_layout

    agent = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "agents",
                         "approach3_timing_mix")
    cfg = training.TrainConfig(preset=preset, env_overrides=(("frame_stack", 4), ("floor_tilt_obs", True)),
                               init_from=agent)
    env_cfg = cfg.env_config()
    params, _ = training.init_params_from(agent, cfg, env_cfg)
    src_cfg, src_nets, src_params, _ = training.load_networks(agent)
    src_layout, dst_layout = observation_layout(src_cfg), observation_layout(env_cfg)
    tilt = np.zeros(dst_layout.size, bool)
    for frame in range(4):
        tilt[dst_layout.slice("floor_tilt", frame)] = True
    rng = np.random.default_rng(1)
    src_obs = rng.normal(size=(16, src_layout.size)).astype(np.float32)
    if preset == "approach3":  # the timing's entries at 0, as approach 3 sees them
        timing = np.zeros(src_layout.size, bool)
        for frame in range(4):
            timing[src_layout.slice("step_timing", frame)] = True
        src_obs[:, timing] = 0.0
    kept = src_obs if preset == "approach3_timing" else src_obs[:, ~timing]
    dst_obs = np.zeros((16, dst_layout.size), np.float32)
    dst_obs[:, ~tilt] = kept
    dst_obs[:, tilt] = rng.normal(size=(16, int(tilt.sum()))) * 0.1
    np.testing.assert_allclose(np.asarray(params[0].mean)[tilt], 0.0)
    np.testing.assert_allclose(np.asarray(params[0].std)[tilt], training.FLOOR_TILT_PRIOR_STD, rtol=1e-6)
    # the summed variance agrees with that std at the source's count, so updates keep it
    count = params[0].count
    count = float(count.hi) * 2.0**32 + float(count.lo) if hasattr(count, "hi") else float(count)
    assert count > 1e5
    np.testing.assert_allclose(np.asarray(params[0].summed_variance)[tilt] / count,
                               training.FLOOR_TILT_PRIOR_STD ** 2, rtol=1e-5)
    np.testing.assert_array_equal(np.asarray(params[0].summed_variance)[~tilt][:8],
                                  np.asarray(src_params[0].summed_variance)[:8])
    np.testing.assert_array_equal(np.asarray(params[0].mean)[~tilt][:8], np.asarray(src_params[0].mean)[:8])
    sizes = FootstepEnv.sizes_only(env_cfg)
    nets = training.network_factory(env_cfg)(sizes["observation_size"], sizes["action_size"],
                                             preprocess_observations_fn=running_statistics.normalize)
    cols = [0, 1, 2, 3, 4, 5, 6, 7] if preset == "approach3_timing" else [0, 1, 2, 4, 5, 6]
    want = np.asarray(src_nets.policy_network.apply(src_params[0], src_params[1], jnp.asarray(src_obs)))
    want = want[:, cols]
    got = np.asarray(nets.policy_network.apply(params[0], params[1], jnp.asarray(dst_obs)))
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(
        np.asarray(nets.value_network.apply(params[0], params[2], jnp.asarray(dst_obs))),
        np.asarray(src_nets.value_network.apply(src_params[0], src_params[2], jnp.asarray(src_obs))),
        rtol=1e-5, atol=1e-5)
    # a source that observes the tilt into a run that does not, or another frame stack: refused
    assert training._observation_entries(dst_layout, src_layout, drop_timing=False) is None
    with pytest.raises(ValueError, match="may be dropped and the floor tilt added"):
        training.init_params_from(agent, cfg, make_env_config(preset, frame_stack=2, floor_tilt_obs=True))


def _ship_agent_script():
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    path = os.path.join(root, "scripts", "ship_agent.py")
    spec = importlib.util.spec_from_file_location("ship_agent", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_a_shipped_agent_tells_its_checkpoint_from_a_swapped_one(standard_run, tmp_path):
    from hrp4_mjx.harness import evaluate

    ship = _ship_agent_script()
    shipped = str(tmp_path / "agent")
    ship.copy_run(standard_run[0], shipped)
    obs = np.random.default_rng(0).normal(size=(16, 27)).astype(np.float32)
    ship.write_reference(shipped, obs)
    same = evaluate.reference_action_error(shipped)
    assert same["action"] < 1e-5 and same["p_act"] == 0.0, same
    assert same["max_abs_reference_action"] > 1e-2  # not a fingerprint of zeros
    # another checkpoint of the same network in its place: the fingerprint no longer holds
    other = str(tmp_path / "other")
    training.train(_cfg("approach3", 200, seed=1), other, progress=False)
    shutil.rmtree(os.path.join(shipped, "checkpoints"))
    shutil.copytree(os.path.join(other, "checkpoints"), os.path.join(shipped, "checkpoints"))
    swapped = evaluate.reference_action_error(shipped)
    assert swapped["action"] > 1e-3, swapped
    os.remove(os.path.join(shipped, evaluate.REFERENCE_ACTIONS))
    with pytest.raises(FileNotFoundError, match="ship_agent"):
        evaluate.reference_action_error(shipped)


def test_shipping_an_earlier_checkpoint_keeps_the_metrics_up_to_it(standard_run, tmp_path):
    """ship_agent's --run RUN/checkpoints/<step>: that checkpoint only, the metrics rows up to
    its step, and no summary.json (it describes the run's end)."""
    ship = _ship_agent_script()
    run = standard_run[0]
    steps = sorted(int(c) for c in os.listdir(os.path.join(run, "checkpoints")))
    shipped = str(tmp_path / "early")
    assert ship.copy_run(os.path.join(run, "checkpoints", f"{steps[0]:012d}"), shipped) == steps[0]
    assert os.listdir(os.path.join(shipped, "checkpoints")) == [f"{steps[0]:012d}"]
    assert not os.path.exists(os.path.join(shipped, "summary.json"))
    with open(os.path.join(run, "metrics.csv")) as f:
        rows = list(csv.reader(f))
    with open(os.path.join(shipped, "metrics.csv")) as f:
        kept = list(csv.reader(f))
    assert kept == [rows[0]] + [r for r in rows[1:] if float(r[0]) <= steps[0]]
    assert len(kept) < len(rows)  # the later rows are gone
    with pytest.raises(ValueError, match="--run: no checkpoint under"):
        ship.copy_run(str(tmp_path / "nothing"), str(tmp_path / "x"))


def test_bad_config_fails_before_compiling():
    with pytest.raises(ValueError, match="preset"):
        training.TrainConfig(preset="approach7")
    with pytest.raises(ValueError, match="xi"):
        training.TrainConfig(env_overrides=(("xi", 2.0),))
    with pytest.raises(ValueError, match="divisible"):
        training.TrainConfig(num_envs=6, batch_size=4, num_minibatches=1).check_batch(1)
    # several devices: each takes batch_size / devices samples of every minibatch
    with pytest.raises(ValueError, match="batch_size = 1 must be divisible by the 2"):
        training.TrainConfig(num_envs=2, batch_size=1, num_minibatches=2).check_batch(2)
    with pytest.raises(ValueError, match="TrainConfig.zero_action_layer = 'yes': must be True or False"):
        training.TrainConfig(zero_action_layer="yes")
    with pytest.raises(ValueError, match="TrainConfig.run_evals = 0: must be True or False"):
        training.TrainConfig(run_evals=0)
    with pytest.raises(ValueError, match="TrainConfig.preset = 'approach7': choose one of"):
        training.TrainConfig(preset="approach7")
    with pytest.raises(ValueError, match=r"TrainConfig.num_envs = 0: must be None \(the device's default\) "
                                         "or an int >= 1"):
        training.TrainConfig(num_envs=0)
    with pytest.raises(ValueError, match=r"TrainConfig.gae_lambda = 0.0: must be in \(0, 1\]"):
        training.TrainConfig(gae_lambda=0.0)
    with pytest.raises(ValueError, match="TrainConfig.entropy_cost = -1: must be a finite number >= 0"):
        training.TrainConfig(entropy_cost=-1)
    with pytest.raises(ValueError, match="TrainConfig.unroll_length = 0: must be an int >= 1"):
        training.TrainConfig(unroll_length=0)
    with pytest.raises(ValueError, match=r"ActionConfig.xi = 2.0: must be in \[0, 1\]"):
        training.TrainConfig(env_overrides=(("xi", 2.0),))


def test_resume_problems_are_refused_before_anything_is_written(tmp_path):
    """train(resume=True) checks the run first (training.resume_point): no checkpoint, another
    preset, or nothing left to train raise without creating or rewriting anything."""
    missing = tmp_path / "missing"
    with pytest.raises(ValueError, match="--resume: no checkpoint"):
        training.train(_cfg("approach3", 400), str(missing), resume=True, progress=False)
    assert not missing.exists()
    run = tmp_path / "run"
    os.makedirs(run / "checkpoints" / f"{100:012d}")
    config = json.dumps({"train": {"preset": "approach3"}})
    (run / "config.json").write_text(config)
    with pytest.raises(ValueError, match="trained with --preset approach3, not --preset hybrid"):
        training.train(_cfg("hybrid", 400), str(run), resume=True, progress=False)
    with pytest.raises(ValueError, match="step 100 >= --timesteps 100"):
        training.train(_cfg("approach3", 100), str(run), resume=True, progress=False)
    assert (run / "config.json").read_text() == config  # never rewritten
