"""python -m train --preset approach3 --out runs/a3 [--num-envs N] [--timesteps T] [--seed S]
[--resume] [--set key=value ...] (EnvConfig keys, or PPO keys of TrainConfig).

Thin: flags -> TrainConfig -> hrp4_mjx.training.train -> run folder.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import json
import sys


def _parse_value(text: str):
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text  # a bare string (e.g. a plan name)


def main(argv=None) -> int:
    from hrp4_mjx import training
    from hrp4_mjx.env_config import EnvConfig

    parser = argparse.ArgumentParser(prog="python -m train", description=__doc__)
    parser.add_argument("--preset", default="approach3", choices=training.PRESETS)
    parser.add_argument("--out", required=True, help="run folder")
    parser.add_argument("--num-envs", type=int)
    parser.add_argument("--timesteps", type=int, help="agent steps in total")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--resume", action="store_true", help="continue from the newest checkpoint in --out")
    parser.add_argument("--distributed", action="store_true",
                        help="call jax.distributed.initialize() first (multi-host; JAX_* env vars)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override an EnvConfig or TrainConfig value")
    args = parser.parse_args(argv)

    if args.distributed:
        import jax

        jax.distributed.initialize()
    train_fields = {f.name for f in dataclasses.fields(training.TrainConfig)}
    env_fields = {f.name for f in dataclasses.fields(EnvConfig)}
    train_kw, env_kw = {}, {}
    try:
        for item in args.set:
            if "=" not in item:
                raise ValueError(f"--set {item!r}: expected KEY=VALUE")
            key, value = item.split("=", 1)
            if key in train_fields and key not in ("env_overrides", "preset"):
                train_kw[key] = _parse_value(value)
            elif key in env_fields:
                env_kw[key] = _parse_value(value)
            else:
                raise ValueError(f"--set {key!r}: not a TrainConfig or EnvConfig key")
        cfg = training.TrainConfig(preset=args.preset, num_envs=args.num_envs, num_timesteps=args.timesteps,
                                   seed=args.seed, env_overrides=tuple(sorted(env_kw.items())), **train_kw)
        import jax

        cfg.check_batch(jax.local_device_count())
    except (ValueError, TypeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    _, _, summary = training.train(cfg, args.out, resume=args.resume)
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
