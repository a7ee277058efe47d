"""Does the reward prefer what the oracle found? An oracle search's best open-loop action
sequences (`python -m eval oracle --out DIR`: DIR/oracle.json, DIR/best_actions.npz)
replayed on the same episodes beside the zero action (the nominal controller), with the
return of each episode: the undiscounted sum of the reward PPO is given, and every term's
share. If the episodes the oracle rescues earn less than their nominal failures, PPO is
pushed towards the nominal controller whatever its exploration finds (CPU, minutes).

Usage: python scripts/oracle_returns.py ORACLE_DIR [ORACLE_DIR ...] OUT.json
  e.g. python scripts/oracle_returns.py docs/eval/oracle_cpu/action_space/timing15 out.json
Each folder's episodes are replayed with its own scenario, approach, action settings and
seed; the output holds every episode's pair of returns and totals by group.
"""

from __future__ import annotations

import json
import os
import sys

import numpy as np

from hrp4_mjx.harness import evaluate, oracle
from hrp4_mjx.rl.env_config import ActionConfig


def replay(folder: str) -> list[dict]:
    """One row per episode of the oracle run in `folder`: success and return (with every
    term) of the zero action and of the oracle's best sequence."""
    with open(os.path.join(folder, "oracle.json")) as f:
        meta = json.load(f)
    best = np.load(os.path.join(folder, "best_actions.npz"))["actions"]
    cfg = evaluate.scenario_env_config(evaluate.nominal_agent(meta["approach"]), meta["scenario"],
                                       action=ActionConfig(**meta["action"]))
    episodes, seed = best.shape[0], meta["seed"]
    agent = oracle._open_loop_agent()  # one compiled program for both replays
    runs = {name: evaluate.run_episodes(cfg, agent, episodes, seed=seed, record=0, actions=acts)
            for name, acts in (("nominal", np.zeros_like(best)), ("oracle", best))}
    rows = []
    for e in range(episodes):
        row = {"folder": folder, "scenario": meta["scenario"], "approach": meta["approach"],
               "seed": seed, "episode": e}
        for name, res in runs.items():
            row[name] = {"success": bool(res["success"][e] > 0), "agent_steps": int(res["steps"][e]),
                         "return": float(res["return"][e]),
                         "terms": {k: float(res[f"reward/{k}"][e]) for k in evaluate.REWARD_TERMS}}
        rows.append(row)
    return rows


def group_means(rows: list[dict]) -> dict:
    """Mean returns of both replays per group of episodes: rescued (the oracle completes
    what the nominal controller does not), both completed, neither completed."""
    groups = {"rescued": lambda r: r["oracle"]["success"] and not r["nominal"]["success"],
              "both_complete": lambda r: r["oracle"]["success"] and r["nominal"]["success"],
              "neither": lambda r: not r["oracle"]["success"] and not r["nominal"]["success"]}
    out = {}
    for name, pick in groups.items():
        sel = [r for r in rows if pick(r)]
        if not sel:
            out[name] = {"episodes": 0}
            continue
        out[name] = {"episodes": len(sel),
                     "oracle_return_higher": sum(r["oracle"]["return"] > r["nominal"]["return"] for r in sel)}
        for run in ("nominal", "oracle"):
            out[name][run] = {"return": float(np.mean([r[run]["return"] for r in sel])),
                              "agent_steps": float(np.mean([r[run]["agent_steps"] for r in sel])),
                              **{k: float(np.mean([r[run]["terms"][k] for r in sel]))
                                 for k in evaluate.REWARD_TERMS}}
    return out


def main(folders: list[str], out: str) -> None:
    rows = [row for folder in folders for row in replay(folder)]
    result = {"folders": folders, "groups": group_means(rows), "episodes": rows}
    print(json.dumps(result["groups"], indent=1))
    with open(out, "w") as f:
        json.dump(result, f, indent=1)


if __name__ == "__main__":
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    main(sys.argv[1:-1], sys.argv[-1])
