"""python -m train --preset approach3 --out runs/a3 [--num-envs N] [--timesteps T] [--seed S]
[--resume] [--set key=value ...] (EnvConfig keys, or PPO keys of TrainConfig; --list-keys
lists them with their types and defaults, EnvConfig's by sub-config). EnvConfig keys are
flat field names (`--set start_level=5`), routed to their sub-config (EnvConfig.levels).

Thin: flags -> TrainConfig -> hrp4_mjx.rl.training.train -> run folder. jax, brax and mujoco
are imported only once the flags are checked (--help and flag errors are instant).
"""

from __future__ import annotations

import argparse
import dataclasses
import difflib
import json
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

# TrainConfig fields that have a flag of their own (--set refuses them, naming the flag)
FLAG_KEYS = {"preset": "--preset", "num_envs": "--num-envs", "num_timesteps": "--timesteps",
             "seed": "--seed", "init_from": "--init-from",
             "env_overrides": "--set KEY=VALUE with EnvConfig keys"}


def build_parser() -> argparse.ArgumentParser:
    from hrp4_mjx.rl.env_config import APPROACHES  # plain dataclasses: no jax

    parser = Parser(prog="python -m train", description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--preset", default="approach3", choices=tuple(APPROACHES),
                        help="the report's approach (action layout, observation, reward)")
    parser.add_argument("--out", help="run folder (required, except with --list-keys)")
    parser.add_argument("--num-envs", type=int,
                        help="parallel training envs (default: 4096 on a GPU, 16 on a CPU)")
    parser.add_argument("--timesteps", type=int,
                        help="agent steps in total (default: 20M on a GPU, 30k on a CPU)")
    parser.add_argument("--seed", type=int, default=0, help="PPO and environment seed")
    parser.add_argument("--resume", action="store_true",
                        help="continue from the newest checkpoint in --out")
    parser.add_argument("--init-from", metavar="DIR",
                        help="start a new run from the newest checkpoint of this run or agent folder "
                             "(a standard agent into a hybrid preset, a step-timing agent into its preset "
                             "without the timing: see TrainConfig.init_from) "
                             "(default: a fresh initialisation)")
    parser.add_argument("--distributed", action="store_true",
                        help="call jax.distributed.initialize() first (multi-host; JAX_* env vars)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override an EnvConfig or TrainConfig value (repeatable; see --list-keys) "
                             "(default: none)")
    parser.add_argument("--list-keys", action="store_true",
                        help="print every --set key with its type and default (under --preset), then exit")
    return parser


def list_keys(preset: str) -> str:
    """Every --set key: name, type and default (EnvConfig's under `preset`'s overrides),
    EnvConfig's grouped by sub-config."""
    from hrp4_mjx.rl import training
    from hrp4_mjx.rl.env_config import SECTIONS, EnvConfig, make_env_config

    env_cfg = make_env_config(preset)
    rows = [("TrainConfig", f.name, str(f.type), repr(f.default))
            for f in dataclasses.fields(training.TrainConfig) if f.name not in FLAG_KEYS]
    groups = {"TrainConfig": "TrainConfig:", "EnvConfig": "EnvConfig:"}
    rows += [("EnvConfig", f.name, str(f.type), repr(getattr(env_cfg, f.name)))
             for f in dataclasses.fields(EnvConfig) if f.name not in SECTIONS]
    for section, cls in SECTIONS.items():
        groups[section] = f"EnvConfig.{section} ({cls.__name__}):"
        rows += [(section, f.name, str(f.type), repr(getattr(getattr(env_cfg, section), f.name)))
                 for f in dataclasses.fields(cls)]
    width = max(len(r[1]) for r in rows)
    type_width = max(len(r[2]) for r in rows)
    lines = [f"--set KEY=VALUE keys (defaults under --preset {preset}; None in TrainConfig = the "
             "device's default, see hrp4_mjx/rl/training.py; EnvConfig keys are flat: --set xi=0.5 "
             "sets EnvConfig.action.xi)"]
    for group, title in groups.items():
        lines.append(title)
        lines += [f"  {name:<{width}}  {typ:<{type_width}}  {default}"
                  for g, name, typ, default in rows if g == group]
    lines.append("set with flags, not --set: " + ", ".join(f"{k} ({v})" for k, v in FLAG_KEYS.items()
                                                          if k != "env_overrides"))
    return "\n".join(lines)


def split_sets(items, train_fields, env_fields):
    """--set KEY=VALUE items -> (TrainConfig kwargs, EnvConfig overrides)."""
    train_kw, env_kw = {}, {}
    for item in items:
        key, value = key_value("--set", item)
        if key in FLAG_KEYS:
            raise UsageError(f"--set {key}: {key} is set with the flag {FLAG_KEYS[key]}, not --set")
        if key in train_fields:
            train_kw[key] = value
        elif key in env_fields:
            env_kw[key] = value
        else:
            close = difflib.get_close_matches(key, sorted(train_fields | env_fields), n=3)
            hint = f" (did you mean {', '.join(close)}?)" if close else ""
            raise UsageError(f"--set {key!r}: not a TrainConfig or EnvConfig key{hint}; "
                             "python -m train --list-keys lists them")
    return train_kw, env_kw


def train_config(preset: str, items, **flags):
    """TrainConfig of `preset` with --set KEY=VALUE `items` (TrainConfig keys as fields,
    EnvConfig keys as env_overrides) and the flags' fields (num_envs, seed, ...): what
    `python -m train` trains, and what a profile file's lines build."""
    from hrp4_mjx.rl import training
    from hrp4_mjx.rl.env_config import FIELD_SECTION

    train_fields = {f.name for f in dataclasses.fields(training.TrainConfig)}
    env_fields = set(FIELD_SECTION)  # flat keys, routed to their sub-configs by make_env_config
    train_kw, env_kw = split_sets(items, train_fields, env_fields)
    return training.TrainConfig(preset=preset, env_overrides=tuple(sorted(env_kw.items())),
                                **flags, **train_kw)


def check_resume(cfg, out: str, resume: bool) -> None:
    """The resume problems training.train() refuses (training.resume_point), before any
    device work; and no silent restart over an existing run."""
    from hrp4_mjx.rl import training

    if resume:
        training.resume_point(cfg.resolved(), out)
        return
    found = training.latest_checkpoint(out)
    if found is not None:
        raise UsageError(f"--out {out!r} already holds a run (checkpoint at step {found[1]}): pass "
                         "--resume to continue it, or choose another --out")


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(join_negative_values(sys.argv[1:] if argv is None else list(argv)))
    try:
        if args.list_keys:
            print(list_keys(args.preset))
            return 0
        if args.out is None:
            raise UsageError("--out is required (the run folder)")
        check_out(args.out)
        if args.init_from is not None and args.resume:
            raise UsageError("--init-from starts a new run; --resume continues one from its own checkpoint "
                             "(drop one of them)")
        if args.init_from is not None and not os.path.isdir(args.init_from):
            raise UsageError(f"--init-from {args.init_from!r}: no such folder")
        if args.init_from is not None and not os.path.isdir(os.path.join(args.init_from, "checkpoints")):
            raise UsageError(f"--init-from {args.init_from!r}: no checkpoints/ in it (a run or agent folder)")
        for flag, value in (("--num-envs", args.num_envs), ("--timesteps", args.timesteps)):
            if value is not None and value < 1:
                raise UsageError(f"{flag} must be >= 1, got {value}")

        import jax

        if args.distributed:  # before anything touches a device
            jax.distributed.initialize()
        from hrp4_mjx.rl import training

        cfg = train_config(args.preset, args.set, num_envs=args.num_envs, num_timesteps=args.timesteps,
                           seed=args.seed, init_from=args.init_from)
        cfg.check_batch(jax.local_device_count())
        check_resume(cfg, args.out, args.resume)
    except (ValueError, TypeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    try:
        _, _, summary = training.train(cfg, args.out, resume=args.resume)
    except ValueError as e:
        if not str(e).startswith(("--resume", "init_from")):
            raise  # not a flag problem: keep the traceback
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
