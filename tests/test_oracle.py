"""Footstep-search oracle (hrp4_mjx/harness/oracle.py) on tiny batches, CPU.

The episodes are a push sweep's (evaluate.push_sweep_grid, the ones `sweep_push` runs):
straight plan, flat floor, one torso push at agent step PUSH_STEP, cut at STEPS agent
steps (success = not terminated by then), so each is ~4 s of walking.
"""

import subprocess
import sys

import numpy as np
import pytest

from hrp4_mjx.harness import evaluate, oracle
from hrp4_mjx.harness.oracle_config import SearchConfig

STEPS = 50
PUSH_STEP = 20  # in the walk (the first swing starts at agent step 14)
# N for one tick towards +x: the nominal controller walks through 0 N and falls about 15
# agent steps after 375 N (it survives 350 N to step 39, 300 N to the end); a search of
# 8 candidates x 2 rounds finds a footstep sequence that survives 375 N (measured on CPU)
FORCES = [0.0, 375.0]


@pytest.fixture(scope="module")
def grid():
    return evaluate.push_sweep_grid(FORCES, 1, directions=1, push_step=PUSH_STEP)


@pytest.fixture(scope="module")
def searched(grid):
    search = SearchConfig(candidates=8, rounds=2)  # the default strategy
    summary, sweeps, res = oracle.oracle_sweep(grid, search=search, max_agent_steps=STEPS)
    return summary, sweeps, res


def test_candidate0_is_the_nominal_episode(grid, searched):
    _, _, res = searched
    cfg = evaluate.sweep_env_config(evaluate.nominal_agent(), "straight", max_agent_steps=STEPS)
    nom = evaluate.run_episodes(cfg, evaluate.nominal_agent(), grid.episodes, seed=0, record=0,
                                forced_push=grid.forced_push)
    success, steps, reasons = oracle._outcomes(nom)
    np.testing.assert_array_equal(res["nominal_success"], success)
    np.testing.assert_array_equal(res["nominal_steps"], steps)
    assert res["nominal_reason"] == reasons
    # the unpushed episode walks to the cut, the pushed one falls well before it
    assert success.tolist() == [True, False] and steps[1] < STEPS - 5


def test_oracle_is_never_below_nominal_and_improves_here(searched):
    summary, sweeps, res = searched
    assert np.all(res["success"] >= res["nominal_success"])
    # a nominal success is kept as the zero action, found in round 0
    assert res["found_round"][0] == 0 and not np.any(res["actions"][0])
    assert res["steps"][0] == STEPS
    # the pushed episode: the nominal controller falls, the search finds a rescue
    assert not res["nominal_success"][1] and res["success"][1] and res["steps"][1] == STEPS
    assert np.any(res["actions"][1]) and np.all(np.abs(res["actions"]) <= 1.0)
    assert summary["nominal"]["successes"] == 1 and summary["oracle"]["successes"] == 2
    assert summary["improved_episodes"] == 1
    lo, hi = summary["oracle"]["success_rate_ci95"]
    assert lo <= summary["oracle"]["success_rate"] <= hi
    # the search went on for the failed episode only: round 0 gives 8 candidates each,
    # round 1 all 16 envs of the batch to the one episode left
    assert res["candidates_simulated"].tolist() == [8, 8 if res["found_round"][1] == 0 else 24]
    assert [sw["agent"] for sw in sweeps] == ["oracle-nominal", "oracle"]
    assert sweeps[0]["limits"] == {"0.0": {"all": 0.0, "any": 0.0}}
    assert sweeps[1]["limits"] == {"0.0": {"all": 375.0, "any": 375.0}}
    assert summary["per_episode"][1]["nominal_reason"] in ("fall", "id_infeasible", "nonfinite",
                                                           "feet_collision")


def test_pushes_do_not_depend_on_the_actions():
    """Two copies of one sim1-like episode (same reset key), zero vs full-bound random
    actions: the same pushes (onset tick, force) while both are alive."""
    cfg = evaluate.scenario_env_config(evaluate.nominal_agent(), "sim1", push_probability=0.5,
                                       max_agent_steps=16)
    key = np.asarray(evaluate.episode_keys(3, 4))[3]
    actions = np.zeros((2, 16, 3), np.float32)
    actions[1] = np.random.default_rng(0).choice([-1.0, 1.0], (16, 3))
    res = evaluate.run_episodes(cfg, oracle._open_loop_agent(), 2, record=2, actions=actions,
                                reset_keys=np.stack([key, key]))
    tr = res["trace"]
    live = tr["live"][0] & tr["live"][1]
    assert live.sum() >= 8
    np.testing.assert_array_equal(tr["push_active"][0][live], tr["push_active"][1][live])
    np.testing.assert_array_equal(tr["push_force"][0][live], tr["push_force"][1][live])
    assert tr["push_active"][0][live].sum() >= 2  # the test sees pushes at all
    # ... while the actions did act: the plans differ
    assert res["interventions"][1] > 0 and res["interventions"][0] == 0
    assert not np.allclose(res["plan_pose"][0], res["plan_pose"][1])


def test_proposals_respect_the_window_and_the_bound():
    rng = np.random.default_rng(0)
    best = np.zeros((6, 50, 3), np.float32)
    fail = np.full(6, 30)
    search = SearchConfig(strategy="window", window=10, knot_every=4)
    cand = oracle.propose(rng, best, fail, search, explore=False)
    assert cand.shape == best.shape and np.all(np.abs(cand) <= 1.0)
    moved = np.any(cand != 0, axis=(0, 2))
    assert not moved[:20].any() and not moved[35:].any() and moved[20:35].all()
    assert np.any(oracle.propose(rng, best, fail, search, explore=True)[:, :20] != 0)
    # time-correlated: consecutive steps differ much less than independent draws would
    noise = oracle.smooth_noise(rng, 64, 50, 3, 5)
    assert np.std(np.diff(noise, axis=1)) < 0.5 * np.std(noise)


def _fake_run_episodes(keys, calls, outcome):
    """A stand-in for evaluate.run_episodes over the episodes whose reset keys are `keys`:
    it records each call (env count, owning episode per env, actions, slopes) in `calls`
    and scores the envs by outcome(owner, actions) -> (success bool, agent steps)."""
    def fake(env_cfg, agent, n, seed=0, record=1, slopes=None, forced_push=None, chunk=20,
             log=None, actions=None, reset_keys=None):
        owner = np.array([int(np.flatnonzero((keys == k).all(axis=1))[0]) for k in np.asarray(reset_keys)])
        calls.append({"n": n, "owner": owner, "actions": actions, "slopes": slopes})
        success, steps = outcome(owner, actions)
        out = {"success": success.astype(float), "steps": steps, "timeout": success.astype(float)}
        out.update({f"reason/{r}": ((~success) & (r == "fall")).astype(float) for r in oracle.REASONS})
        return out
    return fake


def _never_completing_simulator(monkeypatch, episodes, horizon):
    """(calls, cfg): run_episodes replaced by a stand-in in which no candidate of the
    `episodes` episodes completes (each survives 5 agent steps), the oracle's horizon set
    to `horizon` agent steps, and a sweep config cut there; `calls` records every call."""
    keys = np.asarray(evaluate.episode_keys(0, episodes))
    calls = []
    never = lambda owner, actions: (np.zeros(len(owner), bool), np.full(len(owner), 5.0))  # noqa: E731
    monkeypatch.setattr(evaluate, "run_episodes", _fake_run_episodes(keys, calls, never))
    monkeypatch.setattr(oracle, "horizon_steps", lambda env: horizon)
    return calls, evaluate.sweep_env_config(evaluate.nominal_agent(), "straight", max_agent_steps=horizon)


def test_causal_proposals_are_zero_before_act_from():
    rng = np.random.default_rng(1)
    best = np.zeros((4, 30, 4), np.float32)
    act_from = np.array([0, 5, 12, 29])
    for strategy in ("smooth", "window", "iid"):
        search = SearchConfig(strategy=strategy, window=10, knot_every=3)
        for explore in (True, False):
            cand = oracle.propose(rng, best, np.full(4, 20), search, explore=explore, act_from=act_from)
            moved = np.any(cand != 0, axis=2)  # (N, T)
            for n, start in enumerate(act_from):
                assert not moved[n, :start].any(), (strategy, explore, n)
            if strategy != "window":  # the window keeps [10, 25) only; the others move everything
                assert moved[0].all() and moved[2, 12:].all()


def test_causal_search_keeps_every_candidate_nominal_until_act_from(monkeypatch):
    episodes = 3
    calls, cfg = _never_completing_simulator(monkeypatch, episodes, 12)
    act_from = np.array([3, 7, 11])
    res = oracle.run_oracle(cfg, episodes, search=SearchConfig(candidates=4, rounds=2, batch=6),
                            act_from=act_from)
    moved_after = np.zeros(episodes, bool)
    for call in calls:
        for row, e in zip(call["actions"], call["owner"], strict=True):
            assert not np.any(row[:act_from[e]])
            moved_after[e] |= np.any(row[act_from[e]:])
    assert moved_after.all()  # the search still moves every episode's actions from act_from on
    for e in range(episodes):
        assert not np.any(res["actions"][e, :act_from[e]])
    with pytest.raises(ValueError, match="act_from must be"):
        oracle.run_oracle(cfg, episodes, act_from=np.array([1, 2]))
    grid = evaluate.slope_sweep_grid([0.0, 1.0], 1)
    with pytest.raises(ValueError, match="after_push needs a push sweep"):
        oracle.oracle_sweep(grid, after_push=True)


def test_causal_proposals_repeat_the_base_before_act_from():
    rng = np.random.default_rng(2)
    base = rng.uniform(-1.0, 1.0, (3, 20, 4)).astype(np.float32)
    act_from = np.array([0, 6, 19])
    for strategy in ("smooth", "iid"):
        cand = oracle.propose(rng, base, np.full(3, 10), SearchConfig(strategy=strategy), explore=True,
                              act_from=act_from, base=base)
        for n, start in enumerate(act_from):
            np.testing.assert_array_equal(cand[n, :start], base[n, :start])
            assert np.any(cand[n, start:] != base[n, start:])  # from act_from on: searched
        assert np.all(np.abs(cand) <= 1.0)


def test_search_from_a_base_sequence(monkeypatch):
    """run_oracle(base=): candidate 0 is the base (cut to the horizon, clipped to the
    bound), the search moves around it, and a causal search repeats it until act_from."""
    episodes, horizon = 2, 12
    calls, cfg = _never_completing_simulator(monkeypatch, episodes, horizon)
    base = np.random.default_rng(3).uniform(-1.5, 1.5, (episodes, horizon + 5, 3)).astype(np.float32)
    want = np.clip(base[:, :horizon], -1.0, 1.0)
    act_from = np.array([4, 9])
    oracle.run_oracle(cfg, episodes, search=SearchConfig(candidates=3, rounds=2, batch=6),
                      act_from=act_from, base=base)
    first = calls[0]
    for e in range(episodes):
        rows = first["actions"][first["owner"] == e]
        np.testing.assert_array_equal(rows[0], want[e])  # candidate 0
        assert np.any(rows[1:] != want[e])
    for call in calls:
        for row, e in zip(call["actions"], call["owner"], strict=True):
            np.testing.assert_array_equal(row[:act_from[e]], want[e, :act_from[e]])
    with pytest.raises(ValueError, match="base must have shape"):
        oracle.run_oracle(cfg, episodes, base=np.zeros((episodes, horizon, 4)))


def test_agent_start_keeps_a_hybrids_actions_only_where_its_gate_was_open(monkeypatch):
    from hrp4_mjx.rl.env_config import make_env_config

    cfg = make_env_config("hybrid", step_timing_bound=15)  # 3 displacement + timing + gate
    action = np.zeros((2, 3, 5), np.float32)
    action[:, :, :4] = 0.4
    action[0, :, 4] = [1.0, -1.0, 1.0]  # episode 0: gate open, closed, open
    action[1, :, 4] = 1.0
    live = np.array([[True, True, True], [True, True, False]])  # episode 1 ended after 2 steps

    def fake(env_cfg, agent, n, seed=0, record=1, slopes=None, forced_push=None, chunk=20, log=None):
        assert record == n == 2
        return {"trace": {"action": action, "live": live}, "success": np.array([1.0, 0.0])}

    monkeypatch.setattr(evaluate, "run_episodes", fake)
    base, success = oracle.agent_start(evaluate.nominal_agent(), cfg, 2)
    assert success.tolist() == [True, False]
    assert base.shape == (2, 3, 4)
    np.testing.assert_allclose(base[0, :, 0], [0.4, 0.0, 0.4], rtol=1e-6)
    np.testing.assert_allclose(base[1, :, 3], [0.4, 0.4, 0.0], rtol=1e-6)
    # replayed through full_actions the gate is open exactly where the agent's was
    np.testing.assert_array_equal(oracle.full_actions(base, cfg)[0, :, 4], [1.0, -1.0, 1.0])


def test_a_trained_agents_actions_replayed_open_loop_repeat_its_episode(grid):
    """agent_start's sequence, replayed open loop (the search's candidate 0), walks the
    agent's closed-loop episode again: the same CoM path, outcome and length."""
    agent = evaluate.load_agent("agents/approach3_timing_push")
    cfg = evaluate.sweep_env_config(agent, "straight", max_agent_steps=STEPS)
    n, push = grid.episodes, grid.forced_push
    base, success = oracle.agent_start(agent, cfg, n, forced_push=push)
    closed = evaluate.run_episodes(cfg, agent, n, record=n, forced_push=push)
    assert np.any(base != 0)  # the agent acts: not the nominal walk
    replay = evaluate.run_episodes(cfg, agent, n, record=n, forced_push=push,
                                   actions=oracle.full_actions(base, cfg))
    assert success.tolist() == (replay["success"] > 0).tolist()
    np.testing.assert_array_equal(replay["steps"], closed["steps"])
    live = closed["trace"]["live"]
    np.testing.assert_allclose(replay["trace"]["com_pos"][live], closed["trace"]["com_pos"][live], atol=1e-5)


def test_after_push_starts_each_episode_at_the_step_after_its_push(monkeypatch):
    grid = evaluate.push_sweep_grid([300.0], 3, directions=2, push_step=40, phases=3)
    seen = {}

    def fake_run_oracle(cfg, episodes, seed=0, search=None, slopes=None, forced_push=None, log=None,
                        act_from=None, base=None):
        seen["act_from"] = act_from
        z = np.zeros(episodes, bool)
        return {"nominal_success": z, "nominal_steps": np.zeros(episodes, int),
                "nominal_reason": ["fall"] * episodes, "success": z, "steps": np.zeros(episodes, int),
                "reason": ["fall"] * episodes,
                "found_round": np.zeros(episodes, int), "candidates_simulated": np.ones(episodes, int),
                "actions": np.zeros((episodes, 1, 3)), "horizon": 1, "history": [], "wall_s": 0.0}

    monkeypatch.setattr(oracle, "run_oracle", fake_run_oracle)
    summary, _, _ = oracle.oracle_sweep(grid, after_push=True)
    # episode e of a point is pushed at agent step 40 + e % 3, and acts from the step after
    assert seen["act_from"].tolist() == [41, 42, 43, 41, 42, 43]
    assert summary["acts_from"] == "the step after the push"
    oracle.oracle_sweep(grid)
    assert seen["act_from"] is None


def test_search_bookkeeping_with_a_fake_simulator(monkeypatch):
    """Batch chunks of a fixed size, candidate 0 = zero, the episodes' own keys, solved
    episodes dropped, the best kept: checked against a stand-in for run_episodes."""
    episodes, horizon = 3, 12
    keys = np.asarray(evaluate.episode_keys(0, episodes))
    calls = []

    def outcome(owner, actions):
        drive = actions[:, :, 0].mean(axis=1)
        # episode 0: always completed; 1: completed by a forward drive; 2: never
        success = (owner == 0) | ((owner == 1) & (drive > 0.3))
        return success, np.where(success, horizon, 5 + np.round(5 * np.abs(drive))).astype(float)

    monkeypatch.setattr(evaluate, "run_episodes", _fake_run_episodes(keys, calls, outcome))
    monkeypatch.setattr(oracle, "horizon_steps", lambda env: horizon)
    cfg = evaluate.sweep_env_config(evaluate.nominal_agent(), "straight", max_agent_steps=horizon)
    slopes = np.arange(2 * episodes, dtype=np.float32).reshape(episodes, 2) / 100
    search = SearchConfig(candidates=3, rounds=3, batch=4, strategy="smooth")
    res = oracle.run_oracle(cfg, episodes, search=search, slopes=slopes)
    assert all(c["n"] == 4 for c in calls)  # one env count: one compiled program
    # round 0: 9 candidates in 3 calls of 4 (the 3 spare slots are extra candidates)
    r0 = np.concatenate([c["owner"] for c in calls[:3]])
    assert np.bincount(r0).tolist() == [4, 4, 4]
    for c in calls:
        np.testing.assert_array_equal(c["slopes"], slopes[c["owner"]])
    a0 = np.concatenate([c["actions"] for c in calls[:3]])
    first = [int(np.flatnonzero(r0 == e)[0]) for e in range(episodes)]
    assert not np.any(a0[first])  # candidate 0 of every episode: the zero action
    assert res["nominal_success"].tolist() == [True, False, False]
    # episode 0 is never searched again
    assert all(0 not in c["owner"] for c in calls[3:])
    assert res["success"][0] and res["found_round"][0] == 0 and not np.any(res["actions"][0])
    assert not res["success"][2] and res["steps"][2] >= res["nominal_steps"][2]
    assert res["candidates_simulated"][0] == 4 and res["candidates_simulated"].sum() == 4 * len(calls)
    assert [h["oracle_successes"] for h in res["history"]] == sorted(h["oracle_successes"]
                                                                     for h in res["history"])


def test_gate_layout_keeps_the_zero_action_nominal():
    from hrp4_mjx.rl.env_config import make_env_config

    cfg = make_env_config("hybrid")
    searched_actions = np.zeros((2, 3, oracle.searched_dims(cfg)), np.float32)
    searched_actions[1, 1, 0] = 0.5
    full = oracle.full_actions(searched_actions, cfg)
    assert full.shape == (2, 3, 4)
    assert full[0, :, 3].tolist() == [-1.0, -1.0, -1.0] and full[1, :, 3].tolist() == [-1.0, 1.0, -1.0]
    assert oracle.searched_dims(make_env_config("approach3_learned_xi")) == 4
    # the timing entry is searched too, and opens the gate on its own
    timed = make_env_config("hybrid", step_timing_bound=15)
    assert oracle.searched_dims(timed) == 4
    searched_actions = np.zeros((1, 3, 4), np.float32)
    searched_actions[0, 2, 3] = -0.5
    assert oracle.full_actions(searched_actions, timed)[0, :, 4].tolist() == [-1.0, -1.0, 1.0]


def _run(*args):
    return subprocess.run([sys.executable, "-m", "eval", *args], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("args, needle", [
    (("oracle", "--scenario", "sim9"), "sim9"),
    (("oracle", "--scenario", "sim1", "--candidates", "0"),
     "SearchConfig.candidates = 0: must be an int >= 1"),
    (("oracle", "--scenario", "sim1", "--rounds", "-1"), "SearchConfig.rounds = -1: must be an int >= 1"),
    (("oracle", "--scenario", "sim1", "--batch", "0"), "SearchConfig.batch = 0: must be an int >= 1"),
    (("oracle", "--scenario", "sim1", "--strategy", "greedy"), "greedy"),
    (("oracle", "--scenario", "sim1", "--approach", "approach9"), "approach9"),
    (("oracle", "--scenario", "sim1", "--episodes", "0"), "episodes"),
    (("oracle", "--scenario", "sim1", "--max-agent-steps", "0"), "max_agent_steps"),
    (("oracle-sweep-push", "--forces=-5,10"), "-5,10"),
    (("oracle-sweep-push", "--body", "head"), "head"),
    (("oracle-sweep-slope", "--plan", "nowhere"), "nowhere"),
    (("oracle", "--scenario", "sim1", "--action", "action_bnd=0.05"),
     "'action_bnd': not an ActionConfig field"),
    (("oracle", "--scenario", "sim1", "--action", "action_bound=0"),
     "ActionConfig.action_bound = 0: must be a finite number > 0"),
    (("oracle-sweep-slope", "--action", "anti_collision"), "'anti_collision': expected KEY=VALUE"),
    (("oracle-sweep-push", "--from-checkpoint", "nowhere"),
     "--from-checkpoint 'nowhere' is not a run folder"),
    (("oracle-sweep-push", "--from-checkpoint", "agents/approach3", "--action", "action_bound=0.05"),
     "drop --action"),
])
def test_cli_rejects_bad_flags(tmp_path, args, needle):
    out = _run(*args, "--out", str(tmp_path / "o"))
    assert out.returncode == 2, out.stderr
    assert needle in out.stderr
    assert not (tmp_path / "o").exists()


def test_action_flags_widen_the_searched_action_space_and_nothing_else():
    from eval.__main__ import action_overrides

    overrides = action_overrides(["action_bound=0.05", "anti_collision=True"])
    assert overrides == {"action_bound": 0.05, "anti_collision": True}
    agent = evaluate.nominal_agent("approach3")
    base = evaluate.scenario_env_config(agent, "sim3_hard")
    wide = evaluate.scenario_env_config(agent, "sim3_hard", **overrides)
    assert (wide.action.action_bound, wide.action.anti_collision) == (0.05, True)
    assert (base.action.action_bound, base.action.anti_collision) == (0.02, False)
    # the episodes (plan, slope, pushes) are the scenario's
    assert wide.replace(action=base.action) == base
