"""One push of the push polygon, traced agent step by agent step: the IS-MPC's convergence
and ADMM primal residual, the CoM, and whether the physics state is finite. It shows how
a push that fails ends (CPU, a minute).

The polygon's episode e of a direction is pushed at agent step 40 + e % 5 (see
`evaluate.push_sweep_grid`), so `--push-step` 40-44 picks one of its five cases.

Usage: python scripts/trace_push.py --checkpoint agents/approach3 --force 300 \
           --direction 270 --push-step 44 [--from-step 40]
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from hrp4_mjx.harness import evaluate
from hrp4_mjx.harness.evaluate import PUSH_BODIES, ForcedPush


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default=None, help="agent folder (default: the nominal IS-MPC)")
    ap.add_argument("--force", type=float, required=True, help="N, > 0")
    ap.add_argument("--direction", type=float, required=True, help="deg, 0 = +X, 90 = +Y")
    ap.add_argument("--push-step", type=int, default=44, help="agent step of the push (default: 44)")
    ap.add_argument("--from-step", type=int, default=None,
                    help="first agent step printed (default: the push's)")
    args = ap.parse_args(argv)
    if args.force <= 0:
        ap.error(f"--force must be > 0 N, got {args.force}")
    if args.push_step < 0:
        ap.error(f"--push-step must be >= 0, got {args.push_step}")
    agent = evaluate.load_agent(args.checkpoint) if args.checkpoint else evaluate.nominal_agent()
    a = math.radians(args.direction)
    push = ForcedPush(step=np.array([args.push_step], np.int32),
                      force=np.array([[args.force * math.cos(a), args.force * math.sin(a), 0.0]], np.float32),
                      body=PUSH_BODIES["torso"])
    cfg = evaluate.sweep_env_config(agent, "straight")  # the polygon's episodes
    res = evaluate.run_episodes(cfg, agent, 1, seed=0, record=1, forced_push=push)
    reasons = [r for r in evaluate.REASONS if res[f"reason/{r}"][0] > 0]
    print(f"{agent.name}: {args.force:g} N toward {args.direction:g} deg at agent step {args.push_step}: "
          f"{'completed' if res['success'][0] else 'ended by ' + ', '.join(reasons)} "
          f"after {int(res['steps'][0])} agent steps")
    tr = res["trace"]
    live, conv, resid = tr["live"][0], tr["mpc_converged"][0], tr["mpc_primal_residual"][0]
    com, qpos = tr["com_pos"][0], tr["qpos"][0]
    first = args.push_step if args.from_step is None else args.from_step
    print("agent step | IS-MPC ticks converged | max primal residual | CoM x, y, z (m) | finite")
    for s in range(max(0, first), len(live)):
        if not live[s]:
            break
        c = com[s, -1]
        print(f"{s:10d} | {int(conv[s].sum()):2d}/{conv.shape[1]} | {np.max(resid[s]):.3g} | "
              f"{c[0]:.3f}, {c[1]:.3f}, {c[2]:.3f} | {bool(np.isfinite(qpos[s]).all())}")


if __name__ == "__main__":
    main()
