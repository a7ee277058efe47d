"""Ship a trained agent: copy a run folder's config, newest checkpoint (or the one named,
RUN/checkpoints/<step>) and metrics into agents/<name>/, and store reference observations
with the agent's deterministic actions (and the hybrid's p(act)) on them, so a CPU test
can check that the shipped checkpoint is the one that produced them.

    python scripts/ship_agent.py --run RUN_DIR[/checkpoints/STEP] --out agents/approach3 [--scenario sim3]

The observations come from the agent itself walking the scenario (4 episodes, the first
--steps agent steps), so they are the states the agent meets, pushes and slopes included.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys

KEEP = ("config.json", "summary.json", "metrics.csv", "train_metrics.csv")


def copy_run(run_dir: str, out: str) -> int:
    """Copies KEEP and the newest checkpoint folder; returns its step. run_dir may instead
    name one checkpoint folder of a run (RUN/checkpoints/<step>, e.g. the best of a sweep
    over the run's checkpoints): that one is shipped, the metrics keep only the rows up to
    its step, and summary.json, which describes the run's end, is left out."""
    from hrp4_mjx.rl import training

    try:
        run_dir, path, step = training.resolve_checkpoint(run_dir)
    except ValueError as e:
        raise ValueError(f"--run: {e}") from None
    newest = training.latest_checkpoint(run_dir)[1]
    os.makedirs(os.path.join(out, "checkpoints"), exist_ok=True)
    for name in KEEP:
        src = os.path.join(run_dir, name)
        if not os.path.exists(src) or (step < newest and name == "summary.json"):
            continue
        if step < newest and name.endswith(".csv"):
            copy_csv_rows_up_to(src, os.path.join(out, name), step)
        else:
            shutil.copy2(src, os.path.join(out, name))
    dest = os.path.join(out, "checkpoints", os.path.basename(path))
    shutil.rmtree(dest, ignore_errors=True)
    shutil.copytree(path, dest)
    return step


def copy_csv_rows_up_to(src: str, dest: str, step: int) -> None:
    """The header and the rows of a run's metrics CSV whose `step` is at most `step`."""
    import csv

    with open(src, newline="") as f:
        rows = list(csv.reader(f))
    if not rows or rows[0][:1] != ["step"]:
        raise ValueError(f"{src}: expected a metrics CSV whose first column is 'step'")
    with open(dest, "w", newline="") as f:
        csv.writer(f).writerows([rows[0]] + [r for r in rows[1:] if float(r[0]) <= step])


def reference_observations(out: str, scenario: str, steps: int, episodes: int = 4, seed: int = 0):
    """Rolls the shipped agent on the scenario and stores (obs, action, p_act) per step."""
    import jax
    import numpy as np

    from hrp4_mjx.harness import evaluate
    from hrp4_mjx.rl.env import FootstepEnv

    agent = evaluate.load_agent(out, deterministic=True)
    env = FootstepEnv(evaluate.scenario_env_config(agent, scenario))
    reset, advance = jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.advance))
    act = jax.jit(agent.act)
    state = reset(evaluate.episode_keys(seed, episodes))
    key = jax.random.PRNGKey(seed)
    obs = []
    for _ in range(steps):
        key, sub = jax.random.split(key)
        obs.append(np.asarray(state.obs))
        state, _ = advance(state, act(state.obs, sub))
    return write_reference(out, np.concatenate(obs), scenario=scenario, seed=seed, agent=agent)


def write_reference(out: str, obs, scenario: str = "", seed: int = 0, agent=None):
    """Stores `obs` with the shipped agent's deterministic actions (and a hybrid's p(act)) on
    them, computed as evaluate.reference_action_error will recompute them. `agent`: the one
    loaded from `out` with deterministic=True, if the caller has it (else it is loaded)."""
    import numpy as np

    from hrp4_mjx.harness import evaluate

    obs = np.asarray(obs, np.float32)
    agent = agent if agent is not None else evaluate.load_agent(out, deterministic=True)
    actions, p_act = evaluate.deterministic_actions(agent, obs)
    np.savez_compressed(os.path.join(out, evaluate.REFERENCE_ACTIONS), obs=obs, action=actions, p_act=p_act,
                        scenario=scenario, seed=seed)
    return obs, actions


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--run", required=True, help="run folder of a training (python -m train --out), or "
                   "one of its checkpoint folders, RUN/checkpoints/<step>, to ship that checkpoint")
    p.add_argument("--out", required=True, help="the agent's folder, e.g. agents/approach3")
    p.add_argument("--scenario", default="sim3", help="where the reference observations come from")
    p.add_argument("--steps", type=int, default=40, help="agent steps per episode recorded")
    args = p.parse_args(argv)
    if not os.path.isdir(args.run):
        print(f"error: --run {args.run!r} is not a folder", file=sys.stderr)
        return 2
    if args.steps < 1:
        print(f"error: --steps {args.steps} must be >= 1", file=sys.stderr)
        return 2
    step = copy_run(args.run, args.out)
    obs, actions = reference_observations(args.out, args.scenario, args.steps)
    from hrp4_mjx.harness import evaluate

    # read back from the shipped folder, as the CPU test will
    check = evaluate.reference_action_error(args.out)
    print(json.dumps({"agent": args.out, "checkpoint_step": step, "reference_obs": list(obs.shape),
                      "mean_abs_action": float(abs(actions).mean()), "read_back_error": check}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
