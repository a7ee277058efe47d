"""Entry points: `python -m eval walk ...`, `python -m eval bench ...`.

Thin: flags -> config -> library call -> files.
"""

from __future__ import annotations

import argparse
import json
import os
import sys


def _plan_arg(text: str):
    """A plan name, or a JSON list of [vx, vy, omega] triples."""
    text = text.strip()
    if text.startswith("["):
        try:
            return [tuple(v) for v in json.loads(text)]
        except (json.JSONDecodeError, TypeError) as e:
            raise argparse.ArgumentTypeError(f"--plan {text!r} is not a JSON list of triples: {e}") from e
    return text


def _int_list(text: str):
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated ints, got {text!r}") from None
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"batch sizes must be ints >= 1, got {text!r}")
    return values


def _floats3(text: str):
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected fx,fy,fz, got {text!r}") from None
    if len(values) != 3:
        raise argparse.ArgumentTypeError(f"expected 3 comma-separated numbers, got {text!r}")
    return values


def cmd_walk(args) -> int:
    from eval import plots
    from hrp4_mjx import controller as ctl
    from hrp4_mjx import walk
    from hrp4_mjx.robot import load_robot

    opts = walk.WalkOptions(plan=args.plan, num_envs=args.num_envs, slope_x_deg=args.slope_x_deg,
                            slope_y_deg=args.slope_y_deg, push_body=args.push_body,
                            push_force=args.push_force, push_tick=args.push_tick,
                            push_ticks=args.push_ticks, settle_ticks=args.settle_ticks)
    ctrl = ctl.make_controller(load_robot())
    ctl.build_plan(ctrl, opts.plan)  # validate before compiling anything
    os.makedirs(args.out, exist_ok=True)

    def progress(done, total):
        print(f"\r[walk] chunk {done}/{total}", end="", file=sys.stderr, flush=True)

    result = walk.run_walk(ctrl, opts, progress=progress)
    print(file=sys.stderr)
    metrics = result["metrics"]
    with open(os.path.join(args.out, "metrics.json"), "w") as f:
        json.dump(metrics, f, indent=2)

    rec, plan = result["record"], result["plan"]
    landed = walk.landed_soles(plan, rec["sole_pos"][0], rec["sole_yaw"][0])
    name = args.plan if isinstance(args.plan, str) else "custom"
    plots.plot_footsteps(os.path.join(args.out, "footsteps.png"), plan, landed,
                         rec["com_pos"][0, :, :2],
                         title=f"plan '{name}', robot 0: planned (filled) vs actual (outline)")
    print(json.dumps({k: metrics[k] for k in ("plan", "num_envs", "device", "ticks", "ticks_per_s",
                                               "completed", "fell", "max_footstep_error_m",
                                               "max_com_height_error_m")}))
    return 0 if all(metrics["completed"]) else 1


def cmd_bench(args) -> int:
    from hrp4_mjx import bench

    os.makedirs(args.out, exist_ok=True)
    def write(result):  # after every batch size, so a cut-off run keeps what it measured
        with open(os.path.join(args.out, "bench.json"), "w") as f:
            json.dump(result, f, indent=2)

    result = bench.run_bench(args.num_envs, args.ticks, log=lambda s: print(s, file=sys.stderr, flush=True),
                             on_row=write)
    write(result)
    print(json.dumps(result, indent=2))
    return 0


def cmd_bench_env(args) -> int:
    from hrp4_mjx import bench

    os.makedirs(args.out, exist_ok=True)

    def write(result):
        with open(os.path.join(args.out, "bench_env.json"), "w") as f:
            json.dump(result, f, indent=2)

    result = bench.run_env_bench(args.num_envs, args.agent_steps, args.approach,
                                 log=lambda s: print(s, file=sys.stderr, flush=True), on_row=write)
    write(result)
    print(json.dumps(result, indent=2))
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m eval", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("walk", help="walk a plan with the nominal controller (no agent)")
    p.add_argument("--plan", type=_plan_arg, default="straight",
                   help="plan name or JSON list of [vx, vy, omega]")
    p.add_argument("--num-envs", type=int, default=4)
    p.add_argument("--out", required=True)
    p.add_argument("--slope-x-deg", type=float, default=0.0, help="floor tilt about x")
    p.add_argument("--slope-y-deg", type=float, default=0.0, help="floor tilt about y")
    p.add_argument("--push-body", default="torso")
    p.add_argument("--push-force", type=_floats3, default=(0.0, 0.0, 0.0), help="fx,fy,fz in N")
    p.add_argument("--push-tick", type=int, default=0)
    p.add_argument("--push-ticks", type=int, default=0, help="push duration (0 = no push)")
    p.add_argument("--settle-ticks", type=int, default=200)
    p.set_defaults(fn=cmd_walk)

    p = sub.add_parser("bench", help="control ticks/s vs batch size, with raw mjx.step")
    p.add_argument("--num-envs", type=_int_list, default=[1, 1024, 4096, 8192])
    p.add_argument("--ticks", type=int, default=200)
    p.add_argument("--out", required=True)
    p.set_defaults(fn=cmd_bench)

    p = sub.add_parser("bench-env", help="RL environment agent steps/s vs batch size")
    p.add_argument("--num-envs", type=_int_list, default=[4096, 8192])
    p.add_argument("--agent-steps", type=int, default=50)
    p.add_argument("--approach", default="approach3")
    p.add_argument("--out", required=True)
    p.set_defaults(fn=cmd_bench_env)

    args = parser.parse_args(argv)
    try:
        return args.fn(args)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
