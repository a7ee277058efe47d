"""How many of a training profile's episodes the nominal controller completes: a
scenario's plan and pushes on slopes drawn uniformly in a `slope_box` (as the env draws
them in training, DisturbanceConfig.slope_box), success overall and by the slope about x
as a multiple of Sim 3's 3 deg. Episodes the nominal controller fails carry the signal a
footstep policy learns from; episodes it completes teach it not to break them (CPU, minutes).

Usage: python scripts/slope_box_success.py SCENARIO X_LO,X_HI,Y_LO,Y_HI EPISODES OUT.json
  e.g. python scripts/slope_box_success.py sim3 0.04538,0.06981,0.01484,0.02356 128 out.json
  (the box of scripts/train_profile_sim3_family.txt, rad)
"""

from __future__ import annotations

import json
import math
import sys

import numpy as np

from hrp4_mjx.harness import evaluate
from hrp4_mjx.harness.scenarios import SIM3_SLOPE_DEG

X_SCALE_BINS = (0.0, 1.0, 1.1, 1.2, math.inf)  # Sim 3 (1.0), its first failing scales, sim3_hard (1.2)


def main(scenario: str, box: str, episodes: str, out: str) -> None:
    x_lo, x_hi, y_lo, y_hi = (float(v) for v in box.split(","))
    if not (x_lo <= x_hi and y_lo <= y_hi):
        sys.exit(f"slope box {box!r}: expected x_lo <= x_hi and y_lo <= y_hi")
    n = int(episodes)
    rng = np.random.default_rng(0)
    slopes = np.stack([rng.uniform(x_lo, x_hi, n), rng.uniform(y_lo, y_hi, n)], axis=1)
    agent = evaluate.nominal_agent()
    res = evaluate.run_episodes(evaluate.scenario_env_config(agent, scenario), agent, n, seed=0,
                                record=0, slopes=slopes)
    m = evaluate.summarize(res)
    ok = res["success"] > 0
    scale = slopes[:, 0] / math.radians(SIM3_SLOPE_DEG[0])
    bins = []
    for lo, hi in zip(X_SCALE_BINS[:-1], X_SCALE_BINS[1:], strict=True):
        sel = (scale >= lo) & (scale < hi)
        if sel.any():
            bins.append({"x_scale": [lo, hi if math.isfinite(hi) else None],
                         "episodes": int(sel.sum()), "successes": int(ok[sel].sum())})
    result = {"scenario": scenario, "slope_box_rad": [x_lo, x_hi, y_lo, y_hi], "episodes": n,
              "successes": m["successes"], "success_rate_ci95": m["success_rate_ci95"],
              "by_x_scale_of_sim3": bins, "falls_by_reason": m["falls_by_reason"],
              "return_per_episode": m["return_per_episode"], "device": m["device"], "wall_s": m["wall_s"]}
    print(json.dumps(result, indent=1))
    with open(out, "w") as f:
        json.dump(result, f, indent=1)


if __name__ == "__main__":
    if len(sys.argv) != 5:
        sys.exit(__doc__)
    main(*sys.argv[1:])
