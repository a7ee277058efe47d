"""What PPO starts from: a run's untrained policy (its step-0 checkpoint) on a scenario,
its deterministic mode and its samples at several exploration std scales (TrainConfig's
exploration_std_scale). With zero_action_layer the mode is the nominal controller, and the
samples show how much the exploration noise alone costs before anything is learned
(CPU, minutes; the same seed gives every row the same slopes and pushes).

Usage: python scripts/initial_policy_success.py RUN SCENARIO EPISODES SCALES OUT.json
  e.g. python scripts/initial_policy_success.py runs/t sim3 64 1.0,0.4,0.2 out.json
RUN: a run folder with a step-0 checkpoint (any `python -m train` run keeps one).
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile

from hrp4_mjx.harness import evaluate


def untrained_copy(run: str, scale: float, into: str) -> str:
    """A run folder in `into` holding `run`'s step-0 checkpoint and its config with the
    exploration std scale set to `scale`."""
    src = os.path.join(run, "checkpoints", f"{0:012d}")
    if not os.path.isdir(src):
        raise FileNotFoundError(f"{run!r} has no step-0 checkpoint ({src})")
    out = os.path.join(into, f"std_{scale}")
    shutil.copytree(src, os.path.join(out, "checkpoints", f"{0:012d}"))
    with open(os.path.join(run, "config.json")) as f:
        cfg = json.load(f)
    cfg["train"]["exploration_std_scale"] = scale
    with open(os.path.join(out, "config.json"), "w") as f:
        json.dump(cfg, f)
    return out


def row(name: str, agent, scenario: str, episodes: int) -> dict:
    m, res = evaluate.run_scenario(agent, scenario, episodes, seed=0, record=0)
    return {"policy": name, "scenario": scenario, "episodes": episodes, "success_rate": m["success_rate"],
            "ci95": m["success_rate_ci95"], "agent_steps_mean": float(res["steps"].mean()),
            "falls_by_reason": m["falls_by_reason"], "footstep_deviation_m": m["footstep_deviation_m"],
            "device": m["device"], "wall_s": m["wall_s"]}


def main(run: str, scenario: str, episodes: str, scales: str, out: str) -> None:
    scales = [float(s) for s in scales.split(",")]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        first = untrained_copy(run, 1.0, tmp)
        rows.append(row("mode", evaluate.load_agent(first, deterministic=True), scenario, int(episodes)))
        print(json.dumps(rows[-1]), flush=True)
        for s in scales:
            folder = first if s == 1.0 else untrained_copy(run, s, tmp)
            agent = evaluate.load_agent(folder, deterministic=False)
            rows.append(row(f"sampled, exploration_std_scale {s}", agent, scenario, int(episodes)))
            print(json.dumps(rows[-1]), flush=True)
    with open(out, "w") as f:
        json.dump({"run": run, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    if len(sys.argv) != 6:
        sys.exit(__doc__)
    main(*sys.argv[1:])
