"""What an agent does right after a push, beside what the causal search's rescue did there.

A causal timing search (`python -m eval oracle-sweep-push --after-push`) and an agent that
walks the nominal plan until pushed (`act_after_push_window`, or any agent on an episode
where it has not acted before the push) stand in the SAME state on the agent step after
the push: the same walk, the same push. Their actions there can be compared entry by entry.
This script replays the search's push episodes with AGENT, deterministic, and sets its
actions on the STEPS agent steps after each push beside the search's best sequence.

Per push direction, over the episodes the search completed and the agent did not (its
missed rescues) and over all episodes: the mean of each action entry (normalised, in
[-1, 1]), the share of saturated entries (|a| >= SATURATED), and the share of entries whose
sign the agent's action shares with the rescue's. A saturated displacement entry in the
rescues says the per-step bound itself is what the search ran into.

Usage: python scripts/post_push_actions.py AGENT ORACLE_DIR --forces F[,F...] --phases P
       [--episodes E] [--directions 8] [--steps 5] --out OUT.json
  ORACLE_DIR: an `oracle-sweep-push --after-push` output folder (best_actions.npz); the
  grid flags must be the ones it ran with (checked against its episode count).
  e.g. python scripts/post_push_actions.py runs/win20 docs/eval/oracle_cpu/action_space/\\
       timing15_push_5phase_after_push_500N_c32r4 --forces 500 --phases 5 --out out.json
"""

from __future__ import annotations

import argparse
import json

import numpy as np

SATURATED = 0.99


def shared_entries(agent_layout: dict[str, int], oracle_layout: dict[str, int]) -> dict[str, tuple[int, int]]:
    """The action entries both have, by name (as hrp4_mjx.rl.env.action_layout gives them),
    in the agent's order: name -> (the agent's index, the search's index). A hybrid's gate
    or a learned xi the search lacks is left out rather than set beside another entry."""
    return {name: (i, oracle_layout[name]) for name, i in sorted(agent_layout.items(), key=lambda kv: kv[1])
            if name in oracle_layout}


def entry_stats(agent_a: np.ndarray, oracle_a: np.ndarray, names) -> dict:
    """agent_a, oracle_a (N, K, D): the two's actions on the same K agent steps of N
    episodes, entry d of both named names[d]. Per entry: both means, both saturated shares
    and the shared-sign share (of the entries where the rescue's is non-zero)."""
    out = {}
    for d, name in enumerate(names):
        a, o = agent_a[..., d].ravel(), oracle_a[..., d].ravel()
        moved = o != 0
        out[name] = {
            "agent_mean": float(a.mean()) if a.size else None,
            "oracle_mean": float(o.mean()) if o.size else None,
            "agent_saturated": float(np.mean(np.abs(a) >= SATURATED)) if a.size else None,
            "oracle_saturated": float(np.mean(np.abs(o) >= SATURATED)) if o.size else None,
            "same_sign": float(np.mean(np.sign(a[moved]) == np.sign(o[moved]))) if moved.any() else None,
        }
    return out


def compare(agent_actions: np.ndarray, oracle_actions: np.ndarray, push_step: np.ndarray,
            direction: np.ndarray, agent_success: np.ndarray, oracle_success: np.ndarray,
            steps: int, entries: dict[str, tuple[int, int]]) -> dict:
    """agent_actions (E, T, D), oracle_actions (E, T', D'): each episode's actions (zeros
    after it ended); push_step (E,): the agent step each push acted in; direction (E,)
    degrees; entries: name -> (agent index, search index), as shared_entries gives. The
    STEPS agent steps from the one after each push, per direction: over the search's
    rescues the agent missed and over every episode."""
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    if not entries:
        raise ValueError("the agent's and the search's actions share no entry")
    e = len(push_step)
    names = list(entries)
    agent_cols, oracle_cols = [entries[n][0] for n in names], [entries[n][1] for n in names]
    horizon = min(agent_actions.shape[1], oracle_actions.shape[1])
    rows = np.asarray(push_step)[:, None] + 1 + np.arange(steps)[None, :]  # (E, K)
    if rows.max() >= horizon:
        raise ValueError(f"a push at agent step {int(np.max(push_step))} leaves fewer than {steps} "
                         f"steps in the {horizon}-step sequences")
    idx = np.arange(e)[:, None]
    a, o = agent_actions[idx, rows][..., agent_cols], oracle_actions[idx, rows][..., oracle_cols]
    agent_success, oracle_success = np.asarray(agent_success, bool), np.asarray(oracle_success, bool)
    missed = oracle_success & ~agent_success
    out = {"steps_after_push": steps, "episodes": e, "agent_successes": int(agent_success.sum()),
           "oracle_successes": int(oracle_success.sum()), "missed_rescues": int(missed.sum()),
           "by_direction": {}}
    for deg in sorted(set(np.asarray(direction).tolist())):
        m = np.asarray(direction) == deg
        out["by_direction"][f"{deg:g}"] = {
            "episodes": int(m.sum()), "agent_successes": int((agent_success & m).sum()),
            "oracle_successes": int((oracle_success & m).sum()), "missed_rescues": int((missed & m).sum()),
            "all": entry_stats(a[m], o[m], names), "missed": entry_stats(a[m & missed], o[m & missed], names),
        }
    return out


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("agent")
    p.add_argument("oracle_dir")
    p.add_argument("--forces", required=True, help="as the search's --forces (a,b,c)")
    p.add_argument("--phases", type=int, required=True)
    p.add_argument("--episodes", type=int, default=None, help="per point (default: --phases)")
    p.add_argument("--directions", type=int, default=8)
    p.add_argument("--steps", type=int, default=5)
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    if args.steps < 1:
        p.error(f"--steps must be >= 1, got {args.steps}")
    from hrp4_mjx.harness import evaluate  # jax and the simulator only once the flags are checked
    from hrp4_mjx.rl.env import action_layout
    from hrp4_mjx.rl.env_config import env_config_from_dict

    forces = [float(f) for f in args.forces.split(",")]
    grid = evaluate.push_sweep_grid(forces, args.episodes or args.phases, args.directions,
                                    phases=args.phases)
    best = np.load(f"{args.oracle_dir}/best_actions.npz")
    if best["actions"].shape[0] != grid.episodes:
        p.error(f"{args.oracle_dir} holds {best['actions'].shape[0]} episodes, the grid of --forces "
                f"{args.forces} --phases {args.phases} --directions {args.directions} {grid.episodes}")
    with open(f"{args.oracle_dir}/oracle.json") as f:
        oracle_action = json.load(f)["action"]  # the search's action config: its entries' names
    agent = evaluate.load_agent(args.agent)
    cfg = evaluate.sweep_env_config(agent, "straight")
    search_cfg = env_config_from_dict({"action": oracle_action})
    entries = shared_entries(action_layout(cfg), action_layout(search_cfg))
    res = evaluate.run_episodes(cfg, agent, grid.episodes, record=grid.episodes, forced_push=grid.forced_push)
    actions = np.where(res["trace"]["live"][..., None], res["trace"]["action"], 0.0)
    direction = np.repeat([round(np.degrees(a)) for a, _ in grid.points], grid.episodes_per_point)
    out = compare(actions, best["actions"], np.asarray(grid.forced_push.step), direction,
                  res["success"] > 0, best["oracle_success"], args.steps, entries)
    out.update(agent=args.agent, oracle_dir=args.oracle_dir, forces=forces, phases=args.phases,
               per_episode=[{"direction_deg": int(direction[i]), "push_step": int(grid.forced_push.step[i]),
                             "force_n": float(np.linalg.norm(grid.forced_push.force[i])),
                             "agent_success": bool(res["success"][i] > 0),
                             "oracle_success": bool(best["oracle_success"][i])}
                            for i in range(grid.episodes)])
    with open(args.out, "w") as f:
        json.dump(out, f, indent=1)
    for deg, r in out["by_direction"].items():
        m = r["missed"]
        print(f"{deg:>5} deg: agent {r['agent_successes']}/{r['episodes']}, search {r['oracle_successes']}, "
              f"missed {r['missed_rescues']}; missed: " + ", ".join(
                  f"{k} {v['agent_mean']:+.2f}/{v['oracle_mean']:+.2f} sat {v['oracle_saturated']:.2f}"
                  for k, v in m.items() if v["agent_mean"] is not None))


if __name__ == "__main__":
    main()
