"""Entry points: `python -m eval walk | bench | bench-env | scenario | sweep-slope | sweep-push
| oracle | oracle-sweep-slope | oracle-sweep-push | render | report`.

Thin: flags -> config -> library call -> files. Every flag is checked before --out is
created or anything compiles; jax and mujoco are imported only inside the commands
(--help is instant). The same thing has the same flag in every command: --checkpoint
(run folders of trained agents), --push-body (the pushed body), --approach, --robot,
--scenario, --plan, --episodes, --seed, --out.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys

from hrp4_mjx.harness.cli import (
    HelpFormatter,
    Parser,
    UsageError,
    check_out,
    join_negative_values,
    key_value,
)


def _int_at_least(low: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an int >= {low}, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be an int >= {low}, got {value}")
        return value
    parse.__name__ = f"int >= {low}"
    return parse


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return value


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
    from hrp4_mjx.control import controller as ctl
    from hrp4_mjx.control.robot import load_robot
    from hrp4_mjx.harness import plots, walk

    opts = walk.WalkOptions(plan=args.plan, num_envs=args.num_envs, slope_x_deg=args.slope_x_deg,
                            slope_y_deg=args.slope_y_deg, push_body=args.push_body,
                            push_force=args.push_force, push_tick=args.push_tick,
                            push_ticks=args.push_ticks, settle_ticks=args.settle_ticks,
                            id_knows_slope=not args.blind_id)
    from hrp4_mjx.control import disturbances
    from hrp4_mjx.control.plan import check_plan_rows

    check_plan_rows(opts.plan)  # names, shapes, finite values, speed bounds
    robot = load_robot(args.robot)
    ctrl = ctl.make_controller(robot, ctl.default_controller_config(robot, timing=args.timing))
    ctl.build_plan(ctrl, opts.plan)  # the capacity too, before compiling anything
    disturbances.body_id(robot, opts.push_body)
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
                         title=f"{ctrl.robot.name}, plan '{name}', robot 0: planned (filled) "
                               "vs actual (outline)",
                         sole_size=ctrl.robot.sole_size)
    print(json.dumps({k: metrics[k] for k in ("plan", "num_envs", "device", "ticks", "ticks_per_s",
                                               "completed", "fell", "max_footstep_error_m",
                                               "max_com_height_error_m")}))
    return 0 if all(metrics["completed"]) else 1


def cmd_bench(args) -> int:
    from hrp4_mjx.control.robots import robot_spec
    from hrp4_mjx.harness import bench

    robot_spec(args.robot)  # before --out is created
    os.makedirs(args.out, exist_ok=True)

    def write(result):  # after every batch size, so a cut-off run keeps what it measured
        with open(os.path.join(args.out, "bench.json"), "w") as f:
            json.dump(result, f, indent=2)

    result = bench.run_bench(args.num_envs, args.ticks, log=lambda s: print(s, file=sys.stderr, flush=True),
                             on_row=write, robot=args.robot, mpc_vertical=args.mpc_vertical,
                             mpc_admm_coords=args.mpc_admm_coords)
    write(result)
    print(json.dumps(result, indent=2))
    return 0


def cmd_bench_env(args) -> int:
    from hrp4_mjx.harness import bench

    os.makedirs(args.out, exist_ok=True)

    def write(result):
        with open(os.path.join(args.out, "bench_env.json"), "w") as f:
            json.dump(result, f, indent=2)

    result = bench.run_env_bench(args.num_envs, args.agent_steps, args.approach,
                                 log=lambda s: print(s, file=sys.stderr, flush=True), on_row=write)
    write(result)
    print(json.dumps(result, indent=2))
    return 0


def _float_grid(text: str):
    """"a,b,c" or "start:stop:step" (inclusive) -> list of finite floats >= 0 (magnitudes:
    slope angles and push forces; the sweeps' directions cover the signs)."""
    try:
        if ":" in text:
            start, stop, step = (float(v) for v in text.split(":"))
            if not (math.isfinite(start) and math.isfinite(stop) and math.isfinite(step)):
                raise ValueError
            if step <= 0 or stop < start:
                raise ValueError
            values = [start + i * step for i in range(int(round((stop - start) / step)) + 1)]
        else:
            values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a,b,c or start:stop:step with step > 0, got {text!r}") from None
    if not values or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"grid values must be finite numbers, got {text!r}")
    if min(values) < 0:
        raise argparse.ArgumentTypeError(
            f"grid values are magnitudes and must be >= 0 (the sweep's directions cover the signs), "
            f"got {text!r}")
    return values


def _agent(checkpoint, flag="--checkpoint"):
    from hrp4_mjx.harness import evaluate

    if checkpoint is None:
        return evaluate.nominal_agent()
    if not os.path.isdir(checkpoint):
        raise UsageError(f"{flag} {checkpoint!r} is not a run folder")
    return evaluate.load_agent(checkpoint)


def _log(s):
    print(s, file=sys.stderr, flush=True)








def _residual_overrides(args) -> dict:
    """EnvConfig overrides of the residual gate's flags (scenario, render); the error comes
    before anything is run or written."""
    given = {"--residual-threshold": args.residual_threshold, "--residual-kind": args.residual_kind,
             "--residual-hold": args.residual_hold}
    given = {flag: value for flag, value in given.items() if value is not None}
    if not given:
        return {}
    if not args.residual_gate:
        flag, value = next(iter(given.items()))
        raise ValueError(f"{flag} {value} only acts with --residual-gate")
    if args.residual_hold is not None and args.residual_hold < 0:
        raise ValueError(f"--residual-hold must be an int >= 0 (agent steps), got {args.residual_hold}")
    out = {}
    if args.residual_kind is not None:
        out["residual_kind"] = args.residual_kind
    if args.residual_hold is not None:
        out["residual_hold"] = args.residual_hold
    if args.residual_threshold is not None:
        key = "force_threshold" if args.residual_kind == "force" else "residual_threshold"
        out[key] = args.residual_threshold
    return out


def add_residual_flags(p) -> None:
    """--residual-gate, --residual-kind, --residual-threshold and --residual-hold (scenario,
    render, the sweeps)."""
    p.add_argument("--residual-gate", action="store_true",
                   help="the agent acts only while the residual observer flags a disturbance")
    p.add_argument("--residual-kind", choices=("energy", "force"), default=None,
                   help="with --residual-gate: the report's energy observer or the LIP force "
                        "observer, which also sees pushes across the CoM's velocity (default: the "
                        "agent's own, energy unless its config says force)")
    p.add_argument("--residual-threshold", type=_positive_float, default=None,
                   help="the observer's flag threshold on |r|, with --residual-gate: m^2/s for the "
                        "energy kind, m/s^2 for the force kind (default: the agent's own, else 0.02 "
                        "and 2.0)")
    p.add_argument("--residual-hold", type=int, default=None, metavar="STEPS",
                   help="with --residual-gate: the gate stays open for STEPS agent steps after a step "
                        "in which the observer flagged (default: the agent's own, 0 unless its config "
                        "says otherwise: only on the step after a flagged last tick, the report's rule)")


def cmd_scenario(args) -> int:
    from hrp4_mjx.harness import report

    overrides = _residual_overrides(args)
    agent = _agent(args.checkpoint)
    metrics, _ = report.scenario_outputs(agent, args.scenario, args.episodes, args.out, seed=args.seed,
                                         residual_gate=args.residual_gate or None, log=_log, **overrides)
    print(json.dumps(metrics, indent=2))
    return 0


def _check_plan_name(plan: str) -> None:
    from hrp4_mjx.control.plan import NAMED_PLANS

    if plan not in NAMED_PLANS:
        raise UsageError(f"--plan {plan!r}: unknown plan; choose one of {sorted(NAMED_PLANS)}")


def cmd_sweep(args) -> int:
    from hrp4_mjx.harness import evaluate, report

    _check_plan_name(args.plan)
    # the residual gate's flags, and the grids' values, are checked before --out is created
    # without --residual-gate, an agent's own gate (a config that gates it by the observer) holds
    gate = {**({"residual_gate": True} if args.residual_gate else {}), **_residual_overrides(args)}
    if args.command == "sweep-slope":
        evaluate.slope_sweep_grid(args.angles, args.episodes)
    else:
        evaluate.push_sweep_grid(args.forces, args.episodes, directions=args.directions,
                                 push_step=args.push_step, body=args.push_body, phases=args.phases)
    agents = [_agent(c) for c in (args.checkpoint or [None])]
    if args.nominal and args.checkpoint:
        agents.insert(0, evaluate.nominal_agent())
    os.makedirs(args.out, exist_ok=True)
    sweeps = []
    for agent in agents:
        if args.command == "sweep-slope":
            sw = evaluate.sweep_slope(agent, args.angles, args.episodes, plan=args.plan, seed=args.seed,
                                      log=_log, **gate)
        else:
            sw = evaluate.sweep_push(agent, args.forces, args.episodes, directions=args.directions,
                                     plan=args.plan, push_step=args.push_step, body=args.push_body,
                                     seed=args.seed, log=_log, phases=args.phases, **gate)
        sweeps.append(sw)
    kind = "slope" if args.command == "sweep-slope" else "push"
    report.save_sweeps(args.out, kind, sweeps,
                       f"maximum {kind} ({args.episodes} episodes per point, plan {args.plan})")
    print(json.dumps([{k: sw[k] for k in ("agent", "limits")} for sw in sweeps], indent=2))
    return 0


def action_overrides(items) -> dict:
    """--action KEY=VALUE items -> ActionConfig overrides (flat keys), checked: the key is
    an ActionConfig field and the value passes its rules (e.g. action_bound > 0)."""
    from hrp4_mjx.rl.env_config import ActionConfig

    fields = {f.name for f in dataclasses.fields(ActionConfig)}
    out = {}
    for item in items:
        key, value = key_value("--action", item)
        if key not in fields:
            raise UsageError(f"--action {key!r}: not an ActionConfig field; choose from {sorted(fields)}")
        out[key] = value
    try:
        dataclasses.replace(ActionConfig(), **out)
    except (TypeError, ValueError) as err:
        raise UsageError(f"--action: {err}") from None
    return out


def cmd_oracle(args) -> int:
    """Footstep-search oracle on a scenario's episodes or on a sweep's (hrp4_mjx/harness/oracle.py)."""
    from hrp4_mjx.harness.oracle_config import SearchConfig

    # every flag is checked before anything compiles (the search's before jax is imported)
    search = SearchConfig(candidates=args.candidates, rounds=args.rounds, strategy=args.strategy,
                          window=args.window, knot_every=args.knot_every, batch=args.batch,
                          seed=args.search_seed, max_s=args.max_s)
    overrides = action_overrides(args.action)
    import numpy as np

    from hrp4_mjx.harness import evaluate, oracle, report

    if args.command != "oracle":
        _check_plan_name(args.plan)
    evaluate.nominal_agent(args.approach)
    start_agent = None
    if getattr(args, "from_checkpoint", None) is not None:
        if args.action:
            raise UsageError("--from-checkpoint searches the agent's own action space: drop --action")
        start_agent = _agent(args.from_checkpoint, "--from-checkpoint")
    if args.max_agent_steps is not None:
        overrides["max_agent_steps"] = args.max_agent_steps
    if args.command == "oracle":
        summary, res = oracle.oracle_scenario(args.scenario, args.episodes, seed=args.seed, search=search,
                                              approach=args.approach, log=_log, **overrides)
        sweeps = None
    else:
        if args.command == "oracle-sweep-slope":
            grid = evaluate.slope_sweep_grid(args.angles, args.episodes)
        else:
            grid = evaluate.push_sweep_grid(args.forces, args.episodes, directions=args.directions,
                                            push_step=args.push_step, body=args.push_body,
                                            phases=args.phases)
        summary, sweeps, res = oracle.oracle_sweep(grid, plan=args.plan, seed=args.seed, search=search,
                                                   approach=args.approach, log=_log,
                                                   after_push=getattr(args, "after_push", False),
                                                   start_agent=start_agent, **overrides)
    os.makedirs(args.out, exist_ok=True)
    report.write_json(os.path.join(args.out, "oracle.json"), summary)
    # the best sequence found per episode (normalised env actions), to replay or render
    np.savez_compressed(os.path.join(args.out, "best_actions.npz"), actions=res["actions"],
                        oracle_success=res["success"], nominal_success=res["nominal_success"])
    if sweeps is not None:
        kind = sweeps[0]["kind"]
        report.save_sweeps(args.out, kind, sweeps,
                           f"oracle vs nominal: maximum {kind} ({args.episodes} episodes per point)")
    keys = ("scenario", "episodes", "nominal", "oracle", "improved_episodes", "wall_s", "device")
    brief = {k: summary[k] for k in keys}
    if sweeps is not None:
        brief["limits"] = summary["limits"]
    print(json.dumps(brief, indent=2))
    return 0




def cmd_render(args) -> int:
    import numpy as np

    from hrp4_mjx.harness import evaluate, render, report

    if args.width % 2 or args.height % 2 or args.width < 2 or args.height < 2:
        raise ValueError(f"--width/--height must be even and >= 2, got {args.width}x{args.height}")
    if args.stride < 1:
        raise ValueError(f"--stride must be >= 1, got {args.stride}")
    overrides = _residual_overrides(args)
    agent = _agent(args.checkpoint)
    metrics, res = evaluate.run_scenario(agent, args.scenario, 1, seed=args.seed, record=1,
                                         residual_gate=args.residual_gate or None, log=_log,
                                         first_episode=args.episode, **overrides)
    tr, env = res["trace"], res["env"]
    live = tr["live"][0].astype(bool)
    qpos = tr["qpos"][0][live].reshape(-1, tr["qpos"].shape[-1])
    com = tr["com_pos"][0][live].reshape(-1, 3)
    # an episode that ended in a non-finite state is drawn up to its last finite tick
    recorded = int(qpos.shape[0])
    finite = render.finite_prefix(qpos, com)
    if finite == 0:
        raise ValueError(f"--scenario {args.scenario} --seed {args.seed} --episode {args.episode}: its first "
                         "recorded state is not finite, nothing to render")
    qpos, com = qpos[:finite], com[:finite]
    n = int(res["num_steps"][0])
    out_dir = os.path.dirname(os.path.abspath(args.out))
    os.makedirs(out_dir, exist_ok=True)
    info = render.render_rollout(env.ctrl.robot.mj_model, np.asarray(qpos), args.out,
                                 planned_footsteps=res["nominal_pose"][0][:n],
                                 actual_footsteps=res["plan_pose"][0][:n],
                                 pushes=report.pushes_from_trace(tr, 0, env.cfg.action.ticks_per_step),
                                 com_path=np.asarray(com), frame_stride=args.stride,
                                 width=args.width, height=args.height,
                                 foot_size=env.ctrl.robot.sole_size)
    info.update({"scenario": args.scenario, "seed": args.seed, "episode": args.episode,
                 "agent": agent.name, "success": bool(res["success"][0]),
                 "ticks": int(qpos.shape[0])})
    if finite < recorded:
        info["non_finite_from_tick"] = finite  # the recorded ticks from here on were not drawn
    print(json.dumps(info, indent=2, default=str))
    return 0


def cmd_report(args) -> int:
    """Every figure and the comparison table for nominal + the given runs, with an index.
    With --collect, nothing is run: the table and the index are rebuilt from the
    metrics.json / sweep_*.json already under --out (e.g. written by parallel processes)."""
    from hrp4_mjx.harness import evaluate, report

    if args.collect:
        rows, sections, sweeps = report.collect_report(args.out)
        print(report.write_report(args.out, rows, sections, sweeps))
        return 0
    runs = [(c, "--checkpoint") for c in args.checkpoint or []] + [(r, "--runs") for r in args.runs or []]
    trained = [_agent(r, flag) for r, flag in runs]  # a bad folder fails before anything runs
    agents = [evaluate.nominal_agent()] + trained
    print(report.run_report(agents, args.scenarios, args.episodes, args.out, seed=args.seed,
                            sweep_episodes=args.sweep_episodes, angles=args.angles, forces=args.forces,
                            log=_log))
    return 0






def _name_list(text: str):
    from hrp4_mjx.harness.scenarios import SCENARIOS

    names = [v.strip() for v in text.split(",") if v.strip()]
    bad = [n for n in names if n not in SCENARIOS]
    if not names or bad:
        raise argparse.ArgumentTypeError(
            f"unknown scenario(s) {bad or text!r}; choose from {sorted(SCENARIOS)}")
    return names


def build_parser() -> argparse.ArgumentParser:
    """Every command's flags. Imports nothing heavy (no jax, no mujoco)."""
    from hrp4_mjx.harness.oracle_config import STRATEGIES, SearchConfig
    from hrp4_mjx.harness.scenarios import SCENARIOS
    from hrp4_mjx.rl.env_config import APPROACHES

    scenario_help = " | ".join(SCENARIOS)
    parser = Parser(prog="python -m eval", description=__doc__, formatter_class=HelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND",
                                parser_class=Parser)

    def command(name, helptext, fn):
        p = sub.add_parser(name, help=helptext, description=helptext, formatter_class=HelpFormatter)
        p.set_defaults(fn=fn)
        return p

    def add_checkpoints(p, repeatable, nominal_help):
        if repeatable:
            p.add_argument("--checkpoint", nargs="+", action="extend", metavar="RUN",
                           help=f"run folder(s) of trained agents (repeatable; a folder "
                                f"RUN/checkpoints/<step> picks that checkpoint, else the newest) "
                                f"(default: none: {nominal_help})")
        else:
            p.add_argument("--checkpoint", metavar="RUN",
                           help=f"run folder of a trained agent (RUN/checkpoints/<step> picks that "
                                f"checkpoint, else the newest) (default: none: {nominal_help})")

    def add_push_body(p):
        p.add_argument("--push-body", default="torso", help="torso | base (the pushed body)")
        p.add_argument("--body", dest="push_body", default=argparse.SUPPRESS, help=argparse.SUPPRESS)

    p = command("walk", "walk a plan with the nominal controller (no agent)", cmd_walk)
    p.add_argument("--plan", type=_plan_arg, default="straight",
                   help="plan name (hrp4_mjx.control.plan.NAMED_PLANS) or JSON list of [vx, vy, omega] "
                        "(|(vx, vy)| <= 1 m/s, |omega| <= 2 rad/s)")
    p.add_argument("--robot", default="hrp4", help="hrp4 | talos")
    p.add_argument("--num-envs", type=int, default=4, help="robots walking the plan in one batch")
    p.add_argument("--out", required=True, help="folder: metrics.json, footsteps.png")
    p.add_argument("--slope-x-deg", type=float, default=0.0, help="floor tilt about x")
    p.add_argument("--slope-y-deg", type=float, default=0.0, help="floor tilt about y")
    p.add_argument("--push-body", default="torso", help="torso | base | a body name of the robot")
    p.add_argument("--push-force", type=_floats3, default="0,0,0", help="fx,fy,fz in N (world frame)")
    p.add_argument("--push-tick", type=int, default=0, help="first control tick of the push")
    p.add_argument("--push-ticks", type=int, default=0, help="push duration in ticks (0 = no push)")
    p.add_argument("--settle-ticks", type=int, default=200, help="ticks walked after the plan ends")
    p.add_argument("--timing", choices=("reference", "report"), default="reference",
                   help="step timing: the reference CPU controller's 70/30/100 ticks (single, double "
                        "support, preview), which the walk table compares against, or the report's 40/30/150")
    p.add_argument("--blind-id", action="store_true",
                   help="the ID assumes vertical gravity on a slope (default: off: it knows the slope)")

    p = command("bench", "control ticks/s vs batch size, with raw mjx.step", cmd_bench)
    p.add_argument("--num-envs", type=_int_list, default="1,1024,4096,8192", help="batch sizes, a,b,c")
    p.add_argument("--ticks", type=_int_at_least(1), default=200, help="control ticks timed per batch size")
    p.add_argument("--robot", default="hrp4", help="hrp4 | talos")
    p.add_argument("--mpc-vertical", choices=("closed_form", "admm"), default="closed_form",
                   help="the IS-MPC's vertical axis: closed form (default) or through the ADMM "
                        "(the solver before it, for a baseline in the same run)")
    p.add_argument("--mpc-admm-coords", choices=("zmp", "input"), default="zmp",
                   help="the coordinates the IS-MPC's ADMM iterates in: the ZMP offsets (default, one "
                        "horizon-square mat-vec per iteration) or the condensed inputs (the solver "
                        "before it, for a baseline in the same run)")
    p.add_argument("--out", required=True, help="folder: bench.json")

    p = command("bench-env", "RL environment agent steps/s vs batch size", cmd_bench_env)
    p.add_argument("--num-envs", type=_int_list, default="4096,8192", help="batch sizes, a,b,c")
    p.add_argument("--agent-steps", type=_int_at_least(1), default=50,
                   help="agent steps timed per batch size")
    p.add_argument("--approach", default="approach3", choices=tuple(APPROACHES), help="env preset")
    p.add_argument("--out", required=True, help="folder: bench_env.json")

    p = command("scenario", "success rate and the report's plots on a scenario", cmd_scenario)
    add_checkpoints(p, False, "the nominal IS-MPC")
    p.add_argument("--scenario", required=True, help=scenario_help)
    p.add_argument("--episodes", type=int, default=256, help="episodes, in one batch")
    p.add_argument("--seed", type=int, default=0, help="the episodes' seed")
    add_residual_flags(p)
    p.add_argument("--out", required=True, help="folder: metrics.json, footsteps.png, time_series.png")

    for name, helptext in (("sweep-slope", "maximum slope per direction (Figs. 22-23)"),
                           ("sweep-push", "maximum push per direction (Fig. 24)")):
        p = command(name, helptext, cmd_sweep)
        add_checkpoints(p, True, "the nominal IS-MPC")
        p.add_argument("--nominal", action="store_true", help="also sweep the nominal IS-MPC")
        p.add_argument("--episodes", type=int, default=16, help="episodes per grid point")
        p.add_argument("--plan", default="straight", help="plan name (hrp4_mjx.control.plan.NAMED_PLANS)")
        p.add_argument("--seed", type=int, default=0, help="the episodes' seed")
        p.add_argument("--out", required=True, help="folder: sweep_<kind>.json, sweep_<kind>.png")
        add_residual_flags(p)
        if name == "sweep-slope":
            p.add_argument("--angles", type=_float_grid, default="0:8:0.5",
                           help="degrees >= 0, a,b,c or start:stop:step (inclusive), per direction")
        else:
            p.add_argument("--forces", type=_float_grid, default="0:1000:50",
                           help="N >= 0, a,b,c or start:stop:step (inclusive), per direction; "
                                "one push of EnvConfig.disturbance.push_ticks ticks")
            p.add_argument("--directions", type=_int_at_least(1), default=8,
                           help="horizontal push directions, evenly spaced")
            p.add_argument("--push-step", type=_int_at_least(0), default=40,
                           help="agent step of episode 0's push")
            p.add_argument("--phases", type=_int_at_least(1), default=5,
                           help="episode e of a point is pushed at agent step push-step + e %% phases "
                                "(5: most of one step; 14: a whole gait cycle, with --episodes 14)")
            add_push_body(p)

    d = SearchConfig()
    for name, helptext in (("oracle", "footstep-search oracle: the most any footstep policy can do"),
                           ("oracle-sweep-slope", "the oracle on sweep-slope's episodes (slope polygon)"),
                           ("oracle-sweep-push", "the oracle on sweep-push's episodes (push polygon)")):
        p = command(name, helptext, cmd_oracle)
        if name == "oracle":
            p.add_argument("--scenario", required=True, help=scenario_help)
            p.add_argument("--episodes", type=int, default=64,
                           help="episodes 0..N-1 (episode e is the scenario command's episode e)")
        else:
            p.add_argument("--episodes", type=int, default=4, help="episodes per grid point")
            p.add_argument("--plan", default="straight", help="plan name (hrp4_mjx.control.plan.NAMED_PLANS)")
            if name == "oracle-sweep-slope":
                p.add_argument("--angles", type=_float_grid, default="0:8:0.5",
                               help="degrees >= 0, a,b,c or start:stop:step (inclusive)")
            else:
                p.add_argument("--forces", type=_float_grid, default="0:1500:100",
                               help="N >= 0, a,b,c or start:stop:step (inclusive)")
                p.add_argument("--directions", type=_int_at_least(1), default=8,
                               help="horizontal push directions, evenly spaced")
                p.add_argument("--push-step", type=_int_at_least(0), default=40,
                               help="agent step of episode 0's push")
                p.add_argument("--phases", type=_int_at_least(1), default=5,
                               help="episode e of a point is pushed at agent step push-step + e %% phases")
                add_push_body(p)
                p.add_argument("--after-push", action="store_true",
                               help="causal search: walk the nominal plan (or, with --from-checkpoint, "
                                    "repeat the agent's actions) until the agent step after the push "
                                    "(the first a policy sees it on); default: the search may move "
                                    "footsteps before the push too")
            p.add_argument("--from-checkpoint", metavar="RUN", default=None,
                           help="search from what this trained agent did in each episode instead of "
                                "from the zero action, in its action space (--approach is then not "
                                "used); the sweeps are the agent's, its open-loop replay's and the "
                                "oracle's (default: none)")
        p.add_argument("--approach", default="approach3", choices=tuple(APPROACHES),
                       help="action layout searched (hrp4_mjx.rl.env_config.APPROACHES)")
        p.add_argument("--action", action="append", default=[], metavar="KEY=VALUE",
                       help="a wider or other action space than the approach's: an ActionConfig "
                            "field, e.g. --action action_bound=0.05 --action anti_collision=True "
                            "(repeatable; the episodes' disturbances are unchanged)")
        p.add_argument("--seed", type=int, default=0,
                       help="the episodes' seed (as the scenario / sweep commands)")
        p.add_argument("--candidates", type=int, default=d.candidates,
                       help="action sequences per searched episode per round")
        p.add_argument("--rounds", type=int, default=d.rounds,
                       help="search rounds (stops early when every episode is completed)")
        p.add_argument("--strategy", default=d.strategy, help=" | ".join(STRATEGIES))
        p.add_argument("--window", type=int, default=d.window,
                       help="agent steps perturbed before the best candidate's failure (window strategy)")
        p.add_argument("--knot-every", type=int, default=d.knot_every,
                       help="agent steps between perturbation knots")
        p.add_argument("--batch", type=int, default=d.batch, help="envs per simulator call (memory bound)")
        p.add_argument("--search-seed", type=int, default=d.seed, help="the search's own randomness")
        p.add_argument("--max-s", type=float, default=d.max_s,
                       help="wall-clock budget in s: no round starts after it (results are still written) "
                            "(default: none: no budget)")
        p.add_argument("--max-agent-steps", type=int, default=None,
                       help="cut episodes at this many agent steps (success = not terminated by then) "
                            "(default: none: the scenario's EnvConfig.max_agent_steps)")
        p.add_argument("--out", required=True,
                       help="folder: oracle.json, best_actions.npz (+ sweep_<kind>.json/png)")

    p = command("render", "headless mp4 of one scenario episode (EGL / OSMesa)", cmd_render)
    add_checkpoints(p, False, "the nominal IS-MPC")
    p.add_argument("--scenario", required=True, help=scenario_help)
    p.add_argument("--seed", type=int, default=0, help="the episodes' seed")
    p.add_argument("--episode", type=_int_at_least(0), default=0,
                   help="which episode of the seed: the one of this index in `scenario`'s "
                        "metrics.json (failed_episodes) for the same seed, checkpoint and "
                        "residual flags (a deterministic agent)")
    add_residual_flags(p)
    p.add_argument("--stride", type=_int_at_least(1), default=4, help="render every k-th tick (4 -> 25 fps)")
    p.add_argument("--width", type=int, default=640, help="pixels, even")
    p.add_argument("--height", type=int, default=480, help="pixels, even")
    p.add_argument("--out", required=True, help="video path (.mp4)")

    p = command("report", "every scenario table, sweep and figure, with an index page", cmd_report)
    add_checkpoints(p, True, "the nominal IS-MPC only; it is always included")
    p.add_argument("--runs", nargs="*", action="extend", metavar="RUN", help=argparse.SUPPRESS)  # old name
    p.add_argument("--scenarios", type=_name_list, help="scenario names, a,b,c",
                   default="sim1,sim2,sim3,sim3_hard,sim4,sim5_pushes,sim5_slope")
    p.add_argument("--episodes", type=int, default=256, help="episodes per scenario and agent")
    p.add_argument("--sweep-episodes", type=_int_at_least(0), default=16,
                   help="episodes per sweep point (0: no sweeps)")
    p.add_argument("--angles", type=_float_grid, default="0:8:0.5",
                   help="slope sweep, degrees >= 0, a,b,c or start:stop:step")
    p.add_argument("--forces", type=_float_grid, default="0:1000:50",
                   help="push sweep, N >= 0, a,b,c or start:stop:step")
    p.add_argument("--seed", type=int, default=0, help="the episodes' seed")
    p.add_argument("--collect", action="store_true",
                   help="run nothing: rebuild the table and index from the results already under --out")
    p.add_argument("--out", required=True, help="folder: table.md, table.json, index.html, figures")
    return parser


def parse_args(argv=None):
    """(parser, namespace) of a command line; flag errors exit 2 with one line on stderr."""
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    return parser, parser.parse_args(join_negative_values(argv))


def main(argv=None) -> int:
    parser, args = parse_args(argv)
    try:
        if getattr(args, "episodes", 1) < 1:
            raise UsageError(f"--episodes must be >= 1, got {args.episodes}")
        if getattr(args, "scenario", None) is not None:
            from hrp4_mjx.harness.scenarios import SCENARIOS

            if args.scenario not in SCENARIOS:
                raise UsageError(f"--scenario {args.scenario!r}: choose one of {sorted(SCENARIOS)}")
        check_out(args.out, is_file=args.command == "render")
        return args.fn(args)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
