"""How a run's own training episodes end, for several deterministic policies on the same
episodes: what PPO's reward can teach. A policy learns to avoid a fall only from episodes
that fall, so the share of training episodes a policy already survives, and why the others
end (flat or sloped, fall or another termination), says how much signal training gives.

Every policy walks RUN's training distribution (its env config: plans, slopes, pushes,
episode length; curriculum as configured), the same --episodes episodes for each (one
seed: the same reset keys). A policy's own action and observation settings replace RUN's,
so an agent trained without `act_after_push_window` acts on every step here as well.

Usage: python scripts/training_outcomes.py RUN POLICY... --out OUT.json [--episodes 256]
       [--seed 0] [--set KEY=VALUE ...] [--sampled STD_SCALE]
  POLICY: "nominal" (the zero action: the plain IS-MPC) or a run, agent or checkpoint
  folder (its deterministic policy). --set changes RUN's env config as `python -m train
  --set` would (a profile's variant, measured before training on it). --sampled S walks
  each policy's samples at exploration std scale S instead, the episodes PPO itself sees.
  e.g. python scripts/training_outcomes.py runs/a3w nominal runs/a3w \\
       runs/a3w/checkpoints/000000000000 --out out.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os

import jax
import numpy as np

from hrp4_mjx.harness import evaluate
from hrp4_mjx.harness.cli import key_value
from hrp4_mjx.rl.env import FootstepEnv
from hrp4_mjx.rl.env_config import make_env_config
from hrp4_mjx.rl.terminations import REASONS


def outcome_table(res: dict) -> dict:
    """Success and termination reasons of one batch, split into flat and sloped episodes
    (slope exactly zero about both axes: the flat share of a profile's episodes)."""
    flat = np.all(np.asarray(res["slope"]) == 0.0, axis=1)
    pushes = np.asarray(res["detect"]["pushes"])
    success = np.asarray(res["success"]) > 0
    steps, acting = np.asarray(res["steps"]), np.asarray(res["interventions"])
    unfinished = ~np.asarray(res["finished"])
    ended = {r: np.asarray(res[f"reason/{r}"]) > 0 for r in REASONS}
    table = {}
    for name, mask in (("all", np.ones_like(flat)), ("flat", flat), ("sloped", ~flat)):
        n, done = int(mask.sum()), int((success & mask).sum())
        table[name] = {
            "episodes": n,
            "successes": done,
            "success_ci95": list(evaluate.wilson_interval(done, n)) if n else None,
            "pushed_episodes": int(((pushes > 0) & mask).sum()),
            "pushes_per_episode": float(pushes[mask].mean()) if n else None,
            # an episode ending with several reasons at once counts under each
            "ended_by": {r: int((e & mask).sum()) for r, e in ended.items()},
            "unfinished": int((unfinished & mask).sum()),
            "agent_steps_mean": float(steps[mask].mean()) if n else None,
            # the share of agent steps whose action moved the plan: the samples on which
            # PPO's policy gradient sees the action matter (0 for the nominal controller)
            "acting_step_fraction": float(acting[mask].sum() / max(steps[mask].sum(), 1)) if n else None,
        }
    return table


def policy_row(run_cfg, policy: str, episodes: int, seed: int,
               sampled_std_scale: float | None = None) -> dict:
    if policy == "nominal":
        cfg = run_cfg
        agent = evaluate.nominal_agent()  # not called: the zero action is passed open loop
        size = FootstepEnv.sizes_only(cfg)["action_size"]
        res = evaluate.run_episodes(cfg, agent, episodes, seed=seed, record=0,
                                    actions=np.zeros((episodes, 1, size), np.float32))
        name = "nominal"
    else:
        sampled = sampled_std_scale is not None
        agent = evaluate.load_agent(policy, deterministic=not sampled,
                                    exploration_std_scale=sampled_std_scale)
        cfg = dataclasses.replace(run_cfg, action=agent.env_cfg.action,
                                  observation=agent.env_cfg.observation)
        res = evaluate.run_episodes(cfg, agent, episodes, seed=seed, record=0)
        name = agent.name
    return {"policy": name, "folder": policy,
            "sampled_std_scale": None if policy == "nominal" else sampled_std_scale,
            "act_after_push_window": cfg.action.act_after_push_window,
            "outcomes": outcome_table(res), "wall_s": res["wall_s"]}


def with_overrides(cfg, sets: list[str]):
    """`cfg` with --set KEY=VALUE items (flat EnvConfig keys, as `python -m train --set`),
    which win over its own values: a profile's variant measured before it is trained."""
    kw = dict(key_value("--set", item) for item in sets)
    if not kw:
        return cfg
    return make_env_config(None, **{f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)}, **kw)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", help="the run (or agent) folder whose training env config is walked")
    parser.add_argument("policies", nargs="+", metavar="POLICY",
                        help='"nominal" or a run, agent or checkpoint folder')
    parser.add_argument("--episodes", type=int, default=256)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="EnvConfig keys over the run's (a profile's variant), as python -m train --set")
    parser.add_argument("--sampled", type=float, default=None, metavar="STD_SCALE",
                        help="walk each policy's samples at this exploration std scale (what PPO's own "
                             "episodes see), not its deterministic mode; nominal stays the zero action")
    parser.add_argument("--out", required=True, help="a .json file")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error(f"--episodes must be >= 1, got {args.episodes}")
    if args.sampled is not None and not args.sampled > 0:
        parser.error(f"--sampled must be > 0, got {args.sampled}")
    for p in args.policies:
        if p != "nominal" and not os.path.isdir(p):
            parser.error(f"POLICY {p!r}: not 'nominal' and not a folder")
    run_cfg = with_overrides(evaluate.load_agent(args.run).env_cfg, args.set)  # the training env
    rows = []
    for p in args.policies:
        rows.append(policy_row(run_cfg, p, args.episodes, args.seed, args.sampled))
        o = rows[-1]["outcomes"]
        print(f"{rows[-1]['policy']}: flat {o['flat']['successes']}/{o['flat']['episodes']}, "
              f"sloped {o['sloped']['successes']}/{o['sloped']['episodes']} "
              f"({rows[-1]['wall_s']:.0f} s)", flush=True)
        with open(args.out, "w") as f:  # after every policy: a cut run keeps what finished
            json.dump({"run": args.run, "sets": args.set, "episodes": args.episodes, "seed": args.seed,
                       "device": str(jax.devices()[0].device_kind), "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
