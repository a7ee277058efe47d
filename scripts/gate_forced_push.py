"""A hybrid's push sweep with its gate forced open (or shut) on every agent step: what its
Gaussian head would do after a push if the gate let it, beside what it does.

    python scripts/gate_forced_push.py --checkpoint agents/hybrid_timing_mirror \
        --gate open --forces 200:600:100 --episodes 5 --out DIR

A hybrid whose deterministic gate stays shut on flat ground meets every push as the
nominal controller does, so its push polygon is nominal's. This sweep tells whether the
gate is what caps it (the forced-open polygon is higher somewhere) or the footstep and
timing head itself (it is not). Writes DIR/sweep_push.json (the sweep's usual table, the
agent named "<agent>+gate_<open|shut>") and DIR/sweep_push.png.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys


def parse_args(argv=None):
    from eval.__main__ import _float_grid  # the sweeps' own grid syntax and its errors

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", required=True,
                   help="run or agent folder of a hybrid (a policy with a gate)")
    p.add_argument("--gate", required=True, choices=("open", "shut"), help="the gate on every agent step")
    p.add_argument("--forces", type=_float_grid, default="200:600:100",
                   help="start:stop:step in N (stop included), or a,b,c")
    p.add_argument("--episodes", type=int, default=5, help="episodes per point (one push phase each)")
    p.add_argument("--phases", type=int, default=5, help="push phases the episodes of a point spread over")
    p.add_argument("--out", required=True)
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    from hrp4_mjx.harness import evaluate, report
    from hrp4_mjx.rl.env import action_layout

    agent = evaluate.load_agent(args.checkpoint)
    layout = action_layout(agent.env_cfg)
    if "gate" not in layout:
        print(f"--checkpoint {args.checkpoint!r}: its policy has no gate (action {list(layout)})",
              file=sys.stderr)
        return 2
    gate_index = layout["gate"]
    # the env opens the gate where its action entry is > 0 (decode_action)
    value = 1.0 if args.gate == "open" else -1.0

    def act(obs, key):
        return agent.act(obs, key).at[..., gate_index].set(value)

    forced = dataclasses.replace(agent, name=f"{agent.name}+gate_{args.gate}", act=act)
    sweep = evaluate.sweep_push(forced, args.forces, args.episodes, phases=args.phases)
    os.makedirs(args.out, exist_ok=True)
    report.save_sweeps(args.out, "push", [sweep], f"maximum push, gate forced {args.gate}")
    print(json.dumps({"agent": sweep["agent"], "limits": sweep["limits"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
