"""Footstep-search oracle: how much can ANY footstep policy do in a scenario?

For every episode of a scenario (or of a slope / push sweep) the oracle replays that
episode's own disturbances and searches the agent's action space with the batched
simulator for an open-loop displacement sequence that completes it. Episode e is the
episode `evaluate.run_episodes` plays as episode e with the same seed: the same reset key
(`evaluate.episode_keys`), hence the same plan, slope and push randomness. Pushes are
drawn from the episode's key (`EnvState.rng`) inside `FootstepEnv.advance`; their
timing, force and body depend only on that key and on the step timing, which footstep
displacements never change, so every copy of an episode receives the same pushes whatever
its displacements (checked in tests/test_oracle.py; a step-timing action can change the
body a push hits, see below).

Why it is an upper bound: a policy maps what it observes to an action, so whatever it
does in an episode is ONE open-loop action sequence of that episode; the oracle searches
over all such sequences, knowing the future pushes, which no policy does. Its success
is the best a search of this budget found, a lower bound on that true optimum: the
headroom it shows is real (a displacement sequence that completes the episode exists),
the headroom it does not show may still exist beyond its budget. Candidate 0 of every
episode is the zero action (the nominal controller), so the oracle's success is >= the
nominal's by construction; the best candidate per episode is kept across rounds.

Search (per episode, rounds of `candidates` open-loop sequences; actions NORMALISED,
`EnvConfig.action.action_bound` per unit): score = success first, then agent steps survived.
Round 0: the zero action plus time-correlated perturbations of it over the whole horizon;
then, per strategy,
  * "smooth" (default): perturb the best-so-far on the whole horizon;
  * "window": perturb the best-so-far only on the agent steps [f - window, f + window / 2)
    around its failure step f, keeping the actions before (receding as f moves on);
  * "iid": random shooting, a fresh uniform action every agent step (the baseline).
On a push sweep the search may be made causal (`oracle_sweep(after_push=True)`,
`oracle-sweep-push --after-push`): every candidate walks the nominal plan until the agent
step after the push, the first on which a policy observes it. Without it the best
sequences also move footsteps and step timings before the push, which only knowing the
push allows; with it the bound is that of a policy that tracks the plan until pushed
(a hybrid whose gate opens on the push). It may also start from a trained agent
(`oracle_sweep(start_agent=)`, `--from-checkpoint`): candidate 0 is then what the agent
did in each episode, replayed open loop (`agent_start`), and the search perturbs that;
with the causal search every candidate repeats the agent's actions until the step after
the push, so it asks whether the agent's own walk up to the push leaves a rescue.
Perturbations ("smooth", "window") are piecewise linear in time between knots every
`knot_every` agent steps (a footstep lasts 7 agent steps at the report's 40 / 30 tick
timing), knot values N(0, sigma^2) with sigma drawn per candidate from SIGMAS (coarse and
fine moves in the same round), added to the best and clipped to [-1, 1]. Episodes
already completed are not simulated again; every simulator call is `batch` envs (one
compiled program), and the spare slots of the last call of a round go to extra
candidates of the episodes still searched. A wall-clock budget (`max_s`) stops starting
rounds.

Which strategy: measured on this 2-core CPU (float32, report physics: 1-tick pushes,
40 / 30 / 150 timing) on push-sweep episodes (`evaluate.push_sweep_grid`: straight plan,
one torso push in 8 directions), the same episodes and env budget for every strategy,
window 20 unless said; episodes completed (nominal -> smooth / window / iid):
  * push at agent step 20 of 350 / 400 / 450 / 500 N, cut at 50 agent steps (32 episodes),
    8 candidates x 4 rounds (1024 envs): search seed 0: 15 -> 26 / 25 / 22; seed 1:
    15 -> 23 / 23 / 21;
  * push at step 80-84 of 375 / 450 N, cut at 110 (16 episodes; a long quiet prefix, where
    the window should help most), 8 x 3: 12 -> 15 / 14 / 13;
  * push at step 40-44 of 500 / 700 N, cut at 70 (16 episodes), 16 x 3, window 30:
    1 -> 4 / 3 / 5 (too few successes to tell).
Over the four runs "smooth" rescued 25 nominal failures, "window" 22 and "iid" 18 (of 53;
differences of one or two episodes per run, within the noise of runs this small): the
time-correlated searches beat random shooting where successes are not rare, and
restricting them to the failure window gained nothing, so "smooth" is the default.

A step-timing action (`EnvConfig.action.step_timing_bound`, preset approach3_timing) is
searched like the displacement, with one caveat to the bound: a push's body is drawn
among the torso, the base and, in single support only, the swing foot, so a candidate
whose retimed steps put it in double support where the nominal is in single support (or
the reverse) when a push starts may see that push on another body (same tick, force and
offset). Its horizon allows every swing the full lengthening.

The action layout is the approach's (`--approach`, approach3's 3 dims by default): the
displacement (and approach 3b's xi entry) is searched; with a gate (hybrid) the gate is
open on every agent step a candidate displaces anything and closed otherwise, so the
zero action is exactly the nominal agent's.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time

import jax
import numpy as np

from hrp4_mjx.control import controller as ctl
from hrp4_mjx.harness import evaluate
from hrp4_mjx.harness.oracle_config import SIGMAS, STRATEGIES, SearchConfig
from hrp4_mjx.rl.env import FootstepEnv, timing_entry
from hrp4_mjx.rl.env_config import EnvConfig
from hrp4_mjx.rl.terminations import REASONS

_CHUNK = 20  # agent steps per compiled simulator call (run_episodes' default)


@functools.cache
def _open_loop_agent() -> evaluate.Agent:
    """The Agent handed to run_episodes with open-loop actions: never asked to act; one
    object, so every oracle call reuses run_episodes' compiled program."""
    def act(obs, key):
        raise AssertionError("open-loop evaluation does not call act")
    return evaluate.Agent(name="oracle", env_cfg=EnvConfig(), act=act)


def searched_dims(env_cfg: EnvConfig) -> int:
    """Action entries the oracle searches: the displacement (3), approach 3b's xi and the
    step-timing entry (every entry but the gate)."""
    return FootstepEnv.sizes_only(env_cfg)["action_size"] - int(env_cfg.action.gate)


def full_actions(searched: np.ndarray, env_cfg: EnvConfig) -> np.ndarray:
    """(..., T, A) env actions from searched entries (..., T, searched_dims): a gate entry
    (hybrid layout) open (+1) where the displacement or the timing entry is non-zero,
    closed (-1) elsewhere."""
    if not env_cfg.action.gate:
        return searched
    acting = np.any(searched[..., :3] != 0, axis=-1, keepdims=True)
    t = timing_entry(env_cfg)
    if t is not None:
        acting = acting | (searched[..., t:t + 1] != 0)
    return np.concatenate([searched, np.where(acting, 1.0, -1.0).astype(searched.dtype)], axis=-1)


def horizon_steps(env: FootstepEnv) -> int:
    """Agent steps until the plan is completed (step index n - 3), capped by
    max_agent_steps: actions beyond it cannot matter."""
    if not env.cfg.evaluation.eval_plan:
        raise ValueError("the oracle needs an evaluation config (EnvConfig.evaluation.eval_plan set)")
    plan = ctl.build_plan(env.ctrl, env.cfg.evaluation.eval_plan)
    n = int(plan.num_steps)
    # the timing action may lengthen every swing (steps 1 .. n - 2) by its bound
    end = int(plan.start_tick[n - 3]) + (n - 2) * env.cfg.action.step_timing_bound
    return int(min(env.cfg.max_agent_steps, math.ceil(end / env.cfg.action.ticks_per_step) + 1))


def smooth_noise(rng: np.random.Generator, n: int, horizon: int, dims: int, knot_every: int) -> np.ndarray:
    """(n, T, D) N(0, 1) knots every `knot_every` steps (random phase), linear in between."""
    # t below (horizon + knot_every - 2) / knot_every: knots up to one past its floor
    knots = rng.standard_normal((n, (horizon + knot_every - 2) // knot_every + 2, dims)).astype(np.float32)
    t = (np.arange(horizon)[None, :] + rng.integers(0, knot_every, (n, 1))) / knot_every
    i = np.floor(t).astype(np.int64)
    w = (t - i)[..., None].astype(np.float32)
    rows = np.arange(n)[:, None]
    return knots[rows, i] * (1 - w) + knots[rows, i + 1] * w


def propose(rng: np.random.Generator, best: np.ndarray, fail_step: np.ndarray, search: SearchConfig,
            explore: bool, act_from: np.ndarray | None = None, base: np.ndarray | None = None) -> np.ndarray:
    """Candidates (N, T, D) around best (N, T, D) (one row per candidate, already repeated),
    fail_step (N,): the best's agent steps survived. explore: round 0 (no failure step
    known yet: the whole horizon is perturbed). act_from (N,) or None: the first agent step
    each candidate may act on; before it every candidate is `base` (N, T, D), or the zero
    action (nominal) without one."""
    n, horizon, dims = best.shape
    t = np.arange(horizon)[None, :]
    if search.strategy == "iid":
        cand = rng.uniform(-1.0, 1.0, best.shape).astype(np.float32)
    else:
        sigma = rng.choice(np.asarray(SIGMAS, np.float32), n)[:, None, None]
        noise = smooth_noise(rng, n, horizon, dims, search.knot_every) * sigma
        if search.strategy == "window" and not explore:
            f = fail_step[:, None]
            noise = noise * ((t >= f - search.window) & (t < f + search.window // 2))[..., None]
        cand = np.clip(best + noise, -1.0, 1.0).astype(np.float32)
    if act_from is not None:
        fixed = np.zeros_like(cand) if base is None else base
        cand = np.where((t >= np.asarray(act_from)[:, None])[..., None], cand, fixed).astype(np.float32)
    return cand


def _outcomes(res: dict) -> tuple[np.ndarray, np.ndarray, list]:
    """(success (N,) bool, agent steps (N,) int, end reason per env) of run_episodes."""
    success = res["success"] > 0
    reasons = []
    for i in range(len(success)):
        if success[i]:
            reasons.append("timeout" if res["timeout"][i] > 0 else "completed")
        else:
            reasons.append(next((r for r in REASONS if res[f"reason/{r}"][i] > 0), "unfinished"))
    return success, res["steps"].astype(np.int64), reasons


def run_oracle(env_cfg: EnvConfig, episodes: int, seed: int = 0, search: SearchConfig | None = None,
               slopes: np.ndarray | None = None, forced_push: evaluate.ForcedPush | None = None,
               log=None, act_from: np.ndarray | None = None, base: np.ndarray | None = None) -> dict:
    """Search every episode of `run_episodes(env_cfg, ., episodes, seed, slopes=,
    forced_push=)` (see the module docstring). act_from (E,) or None: episode e's
    candidates are the base action before agent step act_from[e] (a causal search: e.g.
    the step after the push, the first a policy could answer it on). base (E, T', D) or
    None: the searched entries of a sequence to start from (`agent_start`: what an agent
    did), instead of the zero action; cut or padded with zeros to the horizon. Returns
    per-episode arrays: nominal_* (candidate 0: the zero action, or the base), success /
    steps / reason / round of the best candidate, its actions (E, T, A), candidates
    simulated; plus per-round totals."""
    search = search or SearchConfig()
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if act_from is not None:
        act_from = np.asarray(act_from)
        if act_from.shape != (episodes,) or np.any(act_from < 0):
            raise ValueError(f"act_from must be ({episodes},) agent steps >= 0, got {act_from!r}")
    if slopes is not None and np.shape(slopes) != (episodes, 2):
        raise ValueError(f"slopes must have shape ({episodes}, 2), got {np.shape(slopes)}")
    if forced_push is not None and np.shape(forced_push.step) != (episodes,):
        raise ValueError(f"forced_push.step must have shape ({episodes},), got {np.shape(forced_push.step)}")
    agent = _open_loop_agent()
    env = evaluate.episode_program(env_cfg, agent, 0, _CHUNK, True)[0]  # the env run_episodes uses
    horizon, dims = horizon_steps(env), searched_dims(env_cfg)
    keys = np.asarray(evaluate.episode_keys(seed, episodes))
    rng = np.random.default_rng(search.seed)
    cands = search.candidates
    batch = min(search.batch, episodes * cands)  # one env count for every call: one compile

    best = np.zeros((episodes, horizon, dims), np.float32)
    if base is not None:
        base = np.asarray(base, np.float32)
        if base.ndim != 3 or base.shape[0] != episodes or base.shape[2] != dims:
            raise ValueError(f"base must have shape ({episodes}, T, {dims}), got {base.shape}")
        n = min(horizon, base.shape[1])
        best[:, :n] = np.clip(base[:, :n], -1.0, 1.0)
    start = best.copy()  # candidate 0 of every episode, and what a causal search keeps until act_from
    best_success = np.zeros(episodes, bool)
    best_steps = np.zeros(episodes, np.int64)
    best_round = np.zeros(episodes, np.int64)
    best_reason = [""] * episodes
    simulated = np.zeros(episodes, np.int64)
    nominal, history, t0 = None, [], time.time()
    for rnd in range(search.rounds):
        todo = np.flatnonzero(~best_success) if rnd else np.arange(episodes)
        if not len(todo):
            break
        if rnd and search.max_s is not None and time.time() - t0 > search.max_s:
            if log:
                log(f"[oracle] wall-clock budget {search.max_s:g} s spent: stopping after {rnd} rounds")
            break
        t_round = time.time()
        calls = -(-len(todo) * cands // batch)
        counts = np.full(len(todo), calls * batch // len(todo))
        counts[: calls * batch % len(todo)] += 1  # spare slots: extra candidates, never padding
        owner = np.repeat(todo, counts)  # (calls * batch,) episode of each env
        first = np.concatenate([[0], np.cumsum(counts)[:-1]])  # each episode's first slot
        cand = propose(rng, best[owner], best_steps[owner], search, explore=rnd == 0,
                       act_from=None if act_from is None else act_from[owner], base=start[owner])
        if rnd == 0:
            cand[first] = start[todo]  # candidate 0: the zero action (nominal), or the base
        success = np.zeros(len(owner), bool)
        steps = np.zeros(len(owner), np.int64)
        reasons = []
        for c in range(calls):
            sl = slice(c * batch, (c + 1) * batch)
            own = owner[sl]
            push = None if forced_push is None else evaluate.ForcedPush(
                step=np.asarray(forced_push.step)[own], force=np.asarray(forced_push.force)[own],
                body=forced_push.body)
            res = evaluate.run_episodes(env_cfg, agent, batch, seed=seed, record=0,
                                        slopes=None if slopes is None else np.asarray(slopes)[own],
                                        forced_push=push, chunk=_CHUNK, reset_keys=keys[own],
                                        actions=full_actions(cand[sl], env_cfg))
            success[sl], steps[sl], r = _outcomes(res)
            reasons += r
            if log:
                log(f"[oracle] round {rnd} call {c + 1}/{calls}: {int(success[sl].sum())}/{batch} "
                    f"candidates completed ({time.time() - t0:.0f} s)")
        if rnd == 0:
            nominal = {"success": success[first].copy(), "steps": steps[first].copy(),
                       "reason": [reasons[i] for i in first]}
        # per episode, the best of this round's candidates (first one on ties: candidate 0
        # in round 0, so a nominal success stays the zero action) against the best so far
        score = success.astype(np.int64) * 10**9 + steps
        for e, lo, n in zip(todo, first, counts, strict=True):
            i = lo + int(np.argmax(score[lo:lo + n]))
            simulated[e] += n
            if rnd == 0 or (success[i], steps[i]) > (best_success[e], best_steps[e]):
                best[e], best_success[e], best_steps[e] = cand[i], success[i], steps[i]
                best_round[e], best_reason[e] = rnd, reasons[i]
        history.append({"round": rnd, "episodes_searched": int(len(todo)), "envs": int(len(owner)),
                        "oracle_successes": int(best_success.sum()), "wall_s": time.time() - t_round})
        if log:
            log(f"[oracle] round {rnd}: {int(best_success.sum())}/{episodes} episodes completed "
                f"(nominal {int(nominal['success'].sum())})")
    return {"nominal_success": nominal["success"], "nominal_steps": nominal["steps"],
            "nominal_reason": nominal["reason"], "success": best_success, "steps": best_steps,
            "reason": best_reason, "found_round": best_round, "candidates_simulated": simulated,
            "actions": full_actions(best, env_cfg), "horizon": horizon, "history": history,
            "wall_s": time.time() - t0}


def agent_start(agent: evaluate.Agent, env_cfg: EnvConfig, episodes: int, seed: int = 0,
                slopes: np.ndarray | None = None, forced_push: evaluate.ForcedPush | None = None,
                log=None) -> tuple[np.ndarray, np.ndarray]:
    """(base (E, T, searched_dims), success (E,) bool): what `agent` did in each episode of
    `run_episodes(env_cfg, agent, episodes, seed, slopes=, forced_push=)`, closed loop, as
    the searched entries of an open-loop sequence for run_oracle's `base` (zeros after its
    episode ended; a hybrid's displacement and timing zeroed where its gate was closed, so
    `full_actions` opens the gate exactly where the agent did), and whether it completed
    each. Replayed open loop the sequence should repeat the agent's episode; the search's
    candidate 0 shows whether it does (a batch of another size may round differently)."""
    res = evaluate.run_episodes(env_cfg, agent, episodes, seed=seed, record=episodes, slopes=slopes,
                                forced_push=forced_push, chunk=_CHUNK, log=log)
    actions = np.where(res["trace"]["live"][..., None], res["trace"]["action"], 0.0).astype(np.float32)
    dims = searched_dims(env_cfg)
    base = actions[..., :dims]
    if env_cfg.action.gate:
        base = base * (actions[..., dims:dims + 1] > 0.0)
    return base, res["success"] > 0  # run_oracle clips the base to the bound


def summarize(res: dict, search: SearchConfig, **meta) -> dict:
    """oracle.json: totals (Wilson 95% intervals), the search's settings and per-episode
    results; `meta` (scenario, seed, ...) first."""
    n = len(res["success"])

    def total(success):
        k = int(np.sum(success))
        return {"successes": k, "success_rate": k / n,
                "success_rate_ci95": list(evaluate.wilson_interval(k, n))}

    per_episode = [{"episode": e, "nominal_success": bool(res["nominal_success"][e]),
                    "nominal_steps": int(res["nominal_steps"][e]), "nominal_reason": res["nominal_reason"][e],
                    "oracle_success": bool(res["success"][e]), "best_steps": int(res["steps"][e]),
                    # the search's score, compared lexicographically
                    "best_score": [int(res["success"][e]), int(res["steps"][e])],
                    "best_reason": res["reason"][e], "found_round": int(res["found_round"][e]),
                    "candidates_simulated": int(res["candidates_simulated"][e])} for e in range(n)]
    return {**meta, "episodes": n, "nominal": total(res["nominal_success"]), "oracle": total(res["success"]),
            "improved_episodes": int(np.sum(res["success"] & ~res["nominal_success"])),
            "candidates": search.candidates, "rounds": search.rounds,
            "search": dataclasses.asdict(search), "horizon_agent_steps": res["horizon"],
            "rounds_run": len(res["history"]), "history": res["history"], "per_episode": per_episode,
            "wall_s": res["wall_s"], "device": str(jax.devices()[0].device_kind)}


def oracle_scenario(scenario: str, episodes: int, seed: int = 0, search: SearchConfig | None = None,
                    approach: str = "approach3", log=None, **overrides) -> tuple[dict, dict]:
    """(oracle.json, raw results) of a named scenario's episodes 0..episodes-1."""
    search = search or SearchConfig()
    cfg = evaluate.scenario_env_config(evaluate.nominal_agent(approach), scenario, **overrides)
    res = run_oracle(cfg, episodes, seed=seed, search=search, log=log)
    return summarize(res, search, scenario=scenario, approach=approach, seed=seed,
                     action=dataclasses.asdict(cfg.action)), res


def oracle_sweep(grid: evaluate.SweepGrid, plan: str = "straight", seed: int = 0,
                 search: SearchConfig | None = None, approach: str = "approach3", log=None,
                 after_push: bool = False, start_agent: evaluate.Agent | None = None,
                 **overrides) -> tuple[dict, list, dict]:
    """(oracle.json, [nominal sweep, oracle sweep], raw results) on a slope / push sweep's
    episodes (`evaluate.slope_sweep_grid` / `push_sweep_grid`, the ones `sweep_slope` /
    `sweep_push` run). The two sweeps have `sweep_<kind>`'s shape (table, limits all /
    any per direction): the nominal's from candidate 0, the oracle's from its best.
    after_push (push sweeps): search only sequences that walk the nominal plan until the
    agent step after the push, the first on which a policy observes it; without it the
    search may also move footsteps before the push, which only knowing it allows.
    start_agent: search from what this trained agent did in each episode (`agent_start`)
    instead of the zero action, in its action layout (`approach` is then not used): with
    after_push every candidate repeats the agent's actions until the step after the push,
    so the bound is that of a policy that walks as this agent does until pushed. The
    sweeps are then [the agent's (closed loop), its replay (candidate 0), the oracle's]."""
    search = search or SearchConfig()
    act_from = None
    if after_push:
        if grid.forced_push is None:
            raise ValueError(f"after_push needs a push sweep's grid, got a {grid.kind} sweep")
        # a push acts in the ticks of its agent step; the next step is the first that sees it
        act_from = np.asarray(grid.forced_push.step) + 1
    cfg = evaluate.sweep_env_config(start_agent or evaluate.nominal_agent(approach), plan, **overrides)
    base = agent_success = None
    if start_agent is not None:
        base, agent_success = agent_start(start_agent, cfg, grid.episodes, seed=seed, slopes=grid.slopes,
                                          forced_push=grid.forced_push, log=log)
    res = run_oracle(cfg, grid.episodes, seed=seed, search=search, slopes=grid.slopes,
                     forced_push=grid.forced_push, log=log, act_from=act_from, base=base)
    sweeps = []
    if start_agent is None:  # (key in oracle.json's limits, sweep name, success)
        rows = [("nominal", "oracle-nominal", res["nominal_success"]), ("oracle", "oracle", res["success"])]
    else:
        rows = [("agent", start_agent.name, agent_success),
                ("replay", f"replay-{start_agent.name}", res["nominal_success"]),
                ("oracle", f"oracle-from-{start_agent.name}", res["success"])]
    for _, name, success in rows:
        table, limits = grid.tables(success)
        sw = {"kind": grid.kind, "agent": name, "plan": plan, **grid.meta,
              "unit": "deg" if grid.kind == "slope" else "N", "table": table, "limits": limits,
              "episodes_per_point": grid.episodes_per_point,
              "wall_s": res["wall_s"], "device": str(jax.devices()[0].device_kind)}
        sweeps.append(sw)
    meta = {"scenario": f"sweep-{grid.kind}", "plan": plan,
            "approach": approach if start_agent is None else None, "seed": seed,
            "action": dataclasses.asdict(cfg.action),
            "acts_from": "the step after the push" if after_push else "step 0",
            "limits": {key: sw["limits"] for (key, _, _), sw in zip(rows, sweeps, strict=True)}}
    if start_agent is not None:
        meta["starts_from"] = start_agent.name
        # candidate 0 is the agent's sequence replayed open loop: where its outcome differs
        # from the agent's own, the search did not start from the agent's episode
        meta["agent_success"] = [bool(x) for x in agent_success]
        meta["replay_matches_agent"] = int(np.sum(agent_success == res["nominal_success"]))
    return summarize(res, search, **meta), sweeps, res


__all__ = ["SearchConfig", "STRATEGIES", "SIGMAS", "run_oracle", "agent_start", "summarize",
           "oracle_scenario", "oracle_sweep", "propose", "smooth_noise", "full_actions", "searched_dims",
           "horizon_steps"]
