"""The nominal controller on the report's physics: scenario tables, polygons, Sim 3 scaled.

One job per call (run several side by side on one GPU: compiles are CPU-bound):

  python scripts/nominal_physics.py scenario --scenario sim1 --out DIR [--episodes 256]
  python scripts/nominal_physics.py slope --out DIR [--angles 0:8:0.5] [--set id_knows_slope=False]
  python scripts/nominal_physics.py push --out DIR [--forces 0:1000:50] [--episodes 5]
  python scripts/nominal_physics.py sim3-scale --scale 1.5 --out DIR [--episodes 256]
  python scripts/nominal_physics.py table --out DIR     (markdown tables of DIR's results)

`sim3-scale` walks Sim 3 (its plan and pushes, the same seeds) on the slope 3 deg about x
plus 1 deg about y multiplied by --scale: the search for `sim3_hard`, the smallest scale
at which the nominal controller fails in at least 90% of episodes. Every job writes one
JSON file to DIR, naming the device it ran on. `--set KEY=VALUE` overrides EnvConfig.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


# the grids and --set values are parsed as `python -m eval` and `python -m train` do
from eval.__main__ import _float_grid as _grid  # noqa: E402
from train.__main__ import _parse_value as _value  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("job", choices=("scenario", "slope", "push", "sim3-scale", "table"))
    parser.add_argument("--out", required=True)
    parser.add_argument("--scenario", default="sim1")
    parser.add_argument("--episodes", type=int, default=None,
                        help="scenario / sim3-scale: 256; slope: 1 per point; push: 5 per point")
    parser.add_argument("--angles", type=_grid, default=_grid("0:8:0.5"), help="deg, a,b,c or lo:hi:step")
    parser.add_argument("--forces", type=_grid, default=_grid("0:1000:50"), help="N, a,b,c or lo:hi:step")
    parser.add_argument("--scale", type=float, default=1.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = parser.parse_args(argv)
    overrides = {}
    for item in args.set:
        if "=" not in item:
            parser.error(f"--set {item!r}: expected KEY=VALUE")
        key, value = item.split("=", 1)
        overrides[key] = _value(value)

    if args.job == "table":
        print(tables(args.out))
        return 0
    from hrp4_mjx.harness import evaluate

    agent = evaluate.nominal_agent()
    os.makedirs(args.out, exist_ok=True)
    log = lambda msg: print(msg, file=sys.stderr, flush=True)  # noqa: E731
    t0 = time.time()
    tag = "".join(f"_{k}-{v}" for k, v in sorted(overrides.items()))
    if args.job in ("scenario", "sim3-scale"):
        scenario = "sim3" if args.job == "sim3-scale" else args.scenario
        if args.job == "sim3-scale":
            overrides.update(fixed_slope_x=math.radians(3.0 * args.scale),
                             fixed_slope_y=math.radians(1.0 * args.scale))
        metrics, _ = evaluate.run_scenario(agent, scenario, args.episodes or 256, seed=args.seed, record=0,
                                           log=log, **overrides)
        metrics["overrides"] = {k: v for k, v in overrides.items()}
        if args.job == "sim3-scale":
            metrics["sim3_scale"] = args.scale
            name = f"sim3_scale{args.scale:g}{tag}.json"
        else:
            name = f"{scenario}{tag}.json"
        result = metrics
    elif args.job == "slope":
        result = evaluate.sweep_slope(agent, args.angles, args.episodes or 1, seed=args.seed, log=log,
                                      **overrides)
        name = f"sweep_slope{tag}.json"
    else:
        result = evaluate.sweep_push(agent, args.forces, args.episodes or 5, seed=args.seed, log=log,
                                     **overrides)
        name = f"sweep_push{tag}.json"
    result["overrides"] = overrides
    result["job_wall_s"] = time.time() - t0
    with open(os.path.join(args.out, name), "w") as f:
        json.dump(result, f, indent=1, default=str)
    summary = {k: result[k] for k in ("success_rate", "success_rate_ci95", "limits", "falls_by_reason")
               if k in result}
    print(json.dumps({"file": name, **summary}))
    return 0


def _pct(m) -> str:
    lo, hi = m["success_rate_ci95"]
    return f"{100 * m['success_rate']:.1f}% | {100 * lo:.1f}-{100 * hi:.1f}%"


def _reasons(m) -> str:
    falls = {k: v for k, v in m["falls_by_reason"].items() if v}
    return ", ".join(f"{k} {v}" for k, v in sorted(falls.items(), key=lambda kv: -kv[1])) or "-"


def tables(folder: str) -> str:
    """Markdown tables of every result JSON in `folder` (scenarios, Sim 3 scaled, sweeps)."""
    import glob

    results = []
    for path in sorted(glob.glob(os.path.join(folder, "*.json"))):
        with open(path) as f:
            results.append((os.path.basename(path), json.load(f)))
    out = []
    scen = [(n, m) for n, m in results if "scenario" in m and "sim3_scale" not in m]
    if scen:
        out += ["| scenario | episodes | success | 95% CI | ended by | device | file |",
                "|---|---:|---:|---|---|---|---|"]
        out += [f"| `{m['scenario']}` | {m['episodes']} | {_pct(m)} | {_reasons(m)} | {m['device']} | {n} |"
                for n, m in scen]
        out.append("")
    scaled = sorted([(m["sim3_scale"], n, m) for n, m in results if "sim3_scale" in m])
    if scaled:
        out += ["| Sim 3 slope x scale | about x / about y (deg) | episodes | success | 95% CI | ended by "
                "| device |",
                "|---:|---|---:|---:|---|---|---|"]
        out += [f"| {k:g} | {3 * k:g} / {k:g} | {m['episodes']} | {_pct(m)} | {_reasons(m)} | {m['device']} |"
                for k, n, m in scaled]
        out.append("")
    for n, sw in results:
        if sw.get("kind") not in ("slope", "push"):
            continue
        unit = sw["unit"]
        lim = sw["limits"]
        out += [f"{n} ({sw['kind']}, {sw['episodes_per_point']} episode(s) per point, overrides "
                f"{sw.get('overrides') or '-'}, {sw['device']}): largest {unit} at which all / any "
                "episodes succeed, every smaller grid value passing too",
                "", "| direction | all | any |", "|---|---:|---:|"]
        out += [f"| {d} | {v['all']:g} | {v['any']:g} |" for d, v in lim.items()]
        out.append("")
    return "\n".join(out)


if __name__ == "__main__":
    sys.exit(main())
