"""Bit-level fingerprint of the RL environment, for showing that a refactor changes nothing.

Complements scripts/behaviour_snapshot.sh (a walk, a sim1 scenario, a tiny training) on
the paths those do not reach: random pushes at a high rate, episodes ending and the env
resetting itself, approach 4's observation and reward, the hybrid gate with a learned
xi, stacked frames, the residual gate, and the evaluation's forced pushes and slopes.
Uses only the public API that exists before and after the env refactor.

    python scripts/env_fingerprint.py OUT.npz                 (CPU, ~10 min on 2 cores)
    python scripts/env_fingerprint.py --compare BEFORE.npz AFTER.npz

--compare requires every array to be bit-for-bit equal (NaN == NaN) and exits 1 otherwise.
"""

from __future__ import annotations

import os
import sys

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import numpy as np  # noqa: E402

STEPS = 30
BATCH = 4
CONFIGS = {
    # pushes at 10x the default rate at the full push range, short episodes (resets)
    "approach3": dict(push_probability=0.3, start_level=30, max_agent_steps=12),
    "approach4": dict(approach="approach4_L", push_probability=0.3, start_level=30, max_agent_steps=12,
                      frame_stack=2),
    "hybrid_xi": dict(approach="hybrid", learn_xi=True, push_probability=0.3, start_level=30,
                      max_agent_steps=12, frame_stack=3),
    "residual_gate": dict(residual_gate=True, residual_threshold=0.005, push_probability=0.5,
                          start_level=30, max_agent_steps=20),
}


def _env_rollout(name, overrides) -> dict:
    import jax

    from hrp4_mjx.rl.env import FootstepEnv as Env
    from hrp4_mjx.rl.env import wrap_for_training
    from hrp4_mjx.rl.env_config import make_env_config
    overrides = dict(overrides)
    cfg = make_env_config(overrides.pop("approach", "approach3"), **overrides)
    env = Env(cfg)
    wrapped = wrap_for_training(env)
    reset, step = jax.jit(wrapped.reset), jax.jit(wrapped.step)
    state = reset(jax.random.split(jax.random.PRNGKey(5), BATCH))
    key = jax.random.PRNGKey(11)
    out = {"obs0": np.asarray(state.obs)}
    rows = {"obs": [], "reward": [], "done": [], "truncation": [], "steps": []}
    metrics = {k: [] for k in state.metrics}
    episode = {k: [] for k in state.info["episode_metrics"]}
    for _ in range(STEPS):
        key, sub = jax.random.split(key)
        action = jax.random.uniform(sub, (BATCH, env.action_size), minval=-1.0, maxval=1.0)
        state = step(state, action)
        rows["obs"].append(np.asarray(state.obs))
        rows["reward"].append(np.asarray(state.reward))
        rows["done"].append(np.asarray(state.done))
        rows["truncation"].append(np.asarray(state.info["truncation"]))
        rows["steps"].append(np.asarray(state.info["steps"]))
        for k in metrics:
            metrics[k].append(np.asarray(state.metrics[k]))
        for k in episode:
            episode[k].append(np.asarray(state.info["episode_metrics"][k]))
    out.update({k: np.stack(v) for k, v in rows.items()})
    out.update({f"metrics/{k}": np.stack(v) for k, v in metrics.items()})
    out.update({f"episode/{k}": np.stack(v) for k, v in episode.items()})
    print(f"[fingerprint] {name}: {int(np.sum(out['done']))} episode ends, "
          f"{float(np.sum(out['metrics/pushes'])):.0f} pushes", file=sys.stderr, flush=True)
    return {f"{name}/{k}": v for k, v in out.items()}


def _evaluation() -> dict:
    from hrp4_mjx.harness import evaluate

    agent = evaluate.nominal_agent()

    def keep(prefix, res):
        out = {}
        for k, v in res.items():
            if k in ("env", "wall_s"):
                continue
            if isinstance(v, dict):
                out.update({f"{prefix}/{k}/{kk}": np.asarray(vv) for kk, vv in v.items()})
            else:
                out[f"{prefix}/{k}"] = np.asarray(v)
        return out

    out = {}
    # forced pushes (torso and base) at fixed steps, some strong enough to end the episode
    grid = evaluate.push_sweep_grid([150.0, 450.0], 2, directions=2, push_step=16)
    cfg = evaluate.sweep_env_config(agent, "straight", max_agent_steps=40)
    out.update(keep("push_torso", evaluate.run_episodes(cfg, agent, grid.episodes, seed=1, record=2,
                                                        forced_push=grid.forced_push)))
    grid = evaluate.push_sweep_grid([300.0], 2, directions=2, push_step=18, body="base")
    out.update(keep("push_base", evaluate.run_episodes(cfg, agent, grid.episodes, seed=2, record=1,
                                                       forced_push=grid.forced_push)))
    # per-episode slopes replacing the scenario's
    grid = evaluate.slope_sweep_grid([4.0, 12.0], 1, directions=("+X", "-Y"))
    out.update(keep("slope", evaluate.run_episodes(cfg, agent, grid.episodes, seed=3, record=1,
                                                   slopes=grid.slopes)))
    # a forward-displacing agent under sim1's random pushes (the displacement in evaluation)
    fwd = evaluate.Agent(name="fwd", env_cfg=agent.env_cfg,
                         act=lambda obs, key: 0.0 * obs[..., :3] + 0.5)
    cfg = evaluate.scenario_env_config(fwd, "sim1", max_agent_steps=40, push_probability=0.3)
    out.update(keep("sim1_fwd", evaluate.run_episodes(cfg, fwd, 4, seed=4, record=2)))
    print("[fingerprint] evaluation done", file=sys.stderr, flush=True)
    return out


def compare(before: str, after: str) -> int:
    a, b = np.load(before), np.load(after)
    bad = []
    for k in sorted(set(a.files) | set(b.files)):
        if k not in a.files or k not in b.files:
            bad.append(f"{k}: only in {'after' if k not in a.files else 'before'}")
            continue
        x, y = a[k], b[k]
        if x.shape != y.shape or x.dtype != y.dtype:
            bad.append(f"{k}: shape/dtype {x.shape} {x.dtype} vs {y.shape} {y.dtype}")
        elif not np.array_equal(x, y, equal_nan=x.dtype.kind in "fc"):
            diff = np.abs(x.astype(np.float64) - y.astype(np.float64))
            bad.append(f"{k}: {int(np.sum(x != y))} of {x.size} entries differ, "
                       f"max |diff| {np.nanmax(diff):.3g}")
    for line in bad:
        print(line)
    print(f"{len(a.files)} / {len(b.files)} arrays compared: "
          f"{'IDENTICAL (bit for bit)' if not bad else f'{len(bad)} DIFFER'}")
    return 1 if bad else 0


def main(argv) -> int:
    if len(argv) == 3 and argv[0] == "--compare":
        return compare(argv[1], argv[2])
    if len(argv) != 1:
        print(__doc__, file=sys.stderr)
        return 2
    # every module is imported before anything runs, so that a file edited meanwhile is
    # not picked up half-way (the fingerprint is of the code as it was at the start)
    import hrp4_mjx.harness.evaluate  # noqa: F401
    import hrp4_mjx.rl.env  # noqa: F401

    out = {}
    for name, overrides in CONFIGS.items():
        out.update(_env_rollout(name, overrides))
    out.update(_evaluation())
    np.savez_compressed(argv[0], **out)
    print(f"[fingerprint] {len(out)} arrays in {argv[0]}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
