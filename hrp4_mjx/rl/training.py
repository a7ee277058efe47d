"""Training: brax PPO on the footstep environment (env.FootstepEnv), in a run folder that
survives interruptions.

`train(TrainConfig, out_dir)`:
  out_dir/config.json          resolved TrainConfig + EnvConfig (what was trained; the env
                               nested by sub-config, {"robot": ..., "action": {...}, ...})
  out_dir/checkpoints/<step>/  orbax checkpoints (brax's format: normalizer, policy, value
                               params + the network config), one per evaluation
  out_dir/metrics.csv          one row per evaluation: step, steps/s, every metric
  out_dir/train_metrics.csv    the training envs' episodes (level, success, rewards)
  out_dir/tb/                  TensorBoard events of the same
  out_dir/summary.json         final evaluation summary

`resume=True` restarts from the newest checkpoint in out_dir: the parameters and the
observation normaliser are restored (brax restores no optimiser state: Adam's moments
restart), the step counter continues from the checkpoint's step, and only the remaining
timesteps are trained. Progress lost by an interruption is at most one evaluation
interval (num_timesteps / num_evals). The training envs' curriculum states live inside
brax's training loop, out of reach of the checkpoint callback, so a resumed run restarts
every training env at the run's last logged mean training level (train_metrics.csv,
rounded; experience 0) instead of at start_level; the evaluation envs keep start_level,
so the evaluation rows of the original and the resumed run stay comparable.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import functools
import json
import math
import os
import sys
import time

import jax
from brax.training import checkpoint as brax_checkpoint  # noqa: E402
from brax.training.acme import running_statistics  # noqa: E402
from brax.training.agents.ppo import networks as ppo_networks  # noqa: E402
from brax.training.agents.ppo import train as ppo  # noqa: E402

from hrp4_mjx.compat import install_brax_shims
from hrp4_mjx.control.validation import (
    bool_rules,
    half_open_unit,
    int_at_least,
    non_negative,
    one_of,
    optional,
    positive,
    validate,
)
from hrp4_mjx.rl import gated_loss
from hrp4_mjx.rl.env_config import APPROACHES, EnvConfig, env_config_from_dict, make_env_config

PRESETS = tuple(APPROACHES)


def _on_gpu() -> bool:
    return jax.default_backend() in ("gpu", "cuda", "rocm")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """PPO settings (report / DESIGN defaults) and the run's size. None = device default."""

    preset: str = "approach3"
    num_envs: int | None = None  # GPU 4096, CPU 16
    num_timesteps: int | None = None  # GPU 20M agent steps, CPU 30k
    seed: int = 0
    learning_rate: float = 1e-3
    entropy_cost: float = 0.01
    discounting: float = 0.99
    gae_lambda: float = 0.95
    clipping_epsilon: float = 0.2
    # brax's PPO loss weighs the value loss by 0.5 (x0.5 of the MSE): the report's w_C = 0.5
    num_updates_per_batch: int = 4  # epochs per rollout (report: 2-10)
    num_minibatches: int | None = None  # GPU 32, CPU 4
    unroll_length: int = 20
    batch_size: int | None = None  # GPU 1024, CPU 16
    reward_scaling: float = 0.01  # rewards are O(1-100) per step, penalties -300
    normalize_observations: bool = True
    # zero the policy's action layer at init, so the untrained agent IS the nominal
    # controller (deterministic action 0, hybrid gate closed); False = the report's random
    # init. See policy.PolicyMLP.
    zero_action_layer: bool = False
    # the policy's Gaussian std is (softplus(scale_raw) + min_std) x this, all through
    # training (the deterministic action, loc, is unaffected): below 1 the untrained policy
    # explores less around the nominal plan (with zero_action_layer its std is 0.69 x this)
    exploration_std_scale: float = 1.0
    # a bias on the policy's action layer (the report has none): with the hybrid head it
    # gives the gate a base rate of its own, so that p(act) can start away from 0.5
    action_layer_bias: bool = False
    # a policy symmetric about the sagittal plane by construction (mirror.py): its output is
    # the average of the network on the observation and, mirrored back, on its mirror image,
    # so it acts on a right-support step as it does, mirrored, on a left-support one. Not the
    # report's; the parameters are the same, so init_from may start it from any agent
    mirror_symmetric: bool = False
    # the PPO policy loss (surrogate, advantage normalisation, entropy bonus) over only the
    # agent steps whose action the env applied, where the env closes the gate itself
    # (act_after_push_window, residual_gate): on a closed step the sampled action changes
    # nothing, and brax's loss, a mean over all samples, adds its noise. The value loss
    # stays over every sample. Not the report's; see gated_loss.py
    policy_loss_on_gated_steps: bool = False
    # a run or agent folder whose newest checkpoint starts this run (a new run only; --resume
    # restores the run's own): hidden layers, value network and observation normaliser
    # copied, the action layer's Gaussian columns copied; a standard agent into a hybrid
    # adds the gate's column (zero weights, bias init_gate_logit with action_layer_bias);
    # a step-timing agent into its preset without the timing drops the timing's
    # observation entries and columns. See init_params_from.
    init_from: str | None = None
    init_gate_logit: float = 0.0  # p(act) at the start = sigmoid(this) (needs action_layer_bias)
    num_evals: int = 10  # also the checkpoint interval
    # brax's evaluator (num_eval_envs episodes from start_level, deterministic policy) at
    # step 0 and after every interval: metrics.csv's eval/* columns and summary.json's
    # final_eval. False skips it and its compile (on an H100 the step-0 evaluation took
    # 112 s, its compile included): for a time-boxed GPU run whose agents are judged by
    # `eval scenario` afterwards. The checkpoints, the time budget and the training
    # envs' rows (train_metrics.csv) are unchanged; metrics.csv then holds brax's
    # training/* rows (losses, sps) only.
    run_evals: bool = True
    num_eval_envs: int | None = None  # GPU 256, CPU 8
    # episode statistics of the TRAINING envs (their own curriculum levels, success, every
    # reward term) into train_metrics.csv / TensorBoard, through brax's episode logger;
    # the evaluation rows (metrics.csv) come from brax's evaluator, whose episodes
    # restart from start_level
    log_training_metrics: bool = True
    training_metrics_steps: int | None = None  # env steps between those rows; None = every PPO step
    # wall-clock budget (s, from the start of train(), compiles included): checked at the
    # end of every interval (brax's progress_fn, with or without its evaluation), after that
    # interval's checkpoint is written, so the run stops cleanly at the first interval end
    # past the budget (up to one interval late) with the newest
    # checkpoint as its result. None = train all num_timesteps.
    max_train_s: float | None = None
    env_overrides: tuple = ()  # (key, value) pairs for EnvConfig

    def resolved(self) -> "TrainConfig":
        gpu = _on_gpu()
        defaults = dict(num_envs=4096 if gpu else 16, num_timesteps=20_000_000 if gpu else 30_000,
                        num_minibatches=32 if gpu else 4, batch_size=1024 if gpu else 16,
                        num_eval_envs=256 if gpu else 8)
        return dataclasses.replace(self, **{k: (getattr(self, k) if getattr(self, k) is not None else v)
                                            for k, v in defaults.items()})

    def __post_init__(self):
        validate(self, _TRAIN_RULES)
        env_cfg = self.env_config()  # validates the env overrides too
        if self.init_gate_logit and not (self.action_layer_bias and env_cfg.action.gate):
            raise ValueError(f"TrainConfig.init_gate_logit = {self.init_gate_logit!r}: the gate's base "
                             "rate is the action layer's bias: needs a hybrid preset and "
                             "action_layer_bias=True")
        if self.policy_loss_on_gated_steps:
            if env_cfg.action.gate:
                raise ValueError(f"TrainConfig.policy_loss_on_gated_steps = True: preset {self.preset!r} "
                                 "learns its gate (the gate is the action there); it is for a gate the "
                                 "env closes itself")
            if not (env_cfg.action.act_after_push_window > 0 or env_cfg.residual.residual_gate):
                raise ValueError("TrainConfig.policy_loss_on_gated_steps = True: the env never closes the "
                                 "action's gate (act_after_push_window = 0, residual_gate = False), so "
                                 "every step would count: set one of them")

    def env_config(self) -> EnvConfig:
        """The preset's EnvConfig with env_overrides (flat keys, routed to their sub-configs)."""
        return make_env_config(self.preset, **dict(self.env_overrides))

    def check_batch(self, devices: int) -> None:
        """brax's divisibility rules, with the values that break them."""
        c = self.resolved()
        if c.num_envs % devices:
            raise ValueError(f"num_envs = {c.num_envs} must be divisible by the {devices} local devices")
        if c.batch_size % devices:
            raise ValueError(f"batch_size = {c.batch_size} must be divisible by the {devices} local devices "
                             f"(each device takes batch_size / devices samples of every minibatch)")
        if (c.batch_size * c.num_minibatches) % c.num_envs:
            raise ValueError(f"batch_size * num_minibatches = {c.batch_size} * {c.num_minibatches} must be "
                             f"divisible by num_envs = {c.num_envs}")


_TRAIN_RULES = {
    "preset": one_of(PRESETS),
    **{name: optional(int_at_least(1), "the device's default")
       for name in ("num_envs", "num_timesteps", "num_minibatches", "batch_size", "num_eval_envs")},
    **{name: positive for name in ("learning_rate", "clipping_epsilon", "reward_scaling",
                                   "exploration_std_scale")},
    **{name: half_open_unit for name in ("discounting", "gae_lambda")},
    "entropy_cost": non_negative,
    "training_metrics_steps": optional(int_at_least(1), "every PPO step"),
    "max_train_s": optional(positive, "no budget"),
    "init_from": optional(lambda v: None if isinstance(v, str) and v else "must be a folder path",
                          "a fresh initialisation"),
    "init_gate_logit": lambda v: (None if isinstance(v, (int, float)) and not isinstance(v, bool)
                                  and math.isfinite(v) else "must be a finite number"),
    **bool_rules(TrainConfig),
    **{name: int_at_least(1) for name in ("num_updates_per_batch", "unroll_length", "num_evals")},
}


def network_factory(env_cfg: EnvConfig, zero_action_layer: bool = False, exploration_std_scale: float = 1.0,
                    action_layer_bias: bool = False, mirror_symmetric: bool = False):
    """The report's networks: policy and value MLPs 2x64 tanh, no bias on the action layer
    (unless action_layer_bias); the hybrid Gaussian-Bernoulli head when the env has the
    gate. zero_action_layer only changes the initialisation (a restored checkpoint's
    parameters replace it); exploration_std_scale scales the Gaussian's std;
    mirror_symmetric makes the policy symmetric about the sagittal plane (TrainConfig's)."""
    import functools

    from hrp4_mjx.rl import mirror, policy

    make = policy.make_hybrid_ppo_networks if env_cfg.action.gate else policy.make_standard_ppo_networks
    return functools.partial(make, zero_action_layer=zero_action_layer, var_scale=exploration_std_scale,
                             action_layer_bias=action_layer_bias,
                             mirror=mirror.policy_mirror(env_cfg) if mirror_symmetric else None)


def latest_checkpoint(run_dir: str) -> tuple[str, int] | None:
    ckpt_dir = os.path.join(run_dir, "checkpoints")
    if not os.path.isdir(ckpt_dir):
        return None
    steps = sorted(int(d) for d in os.listdir(ckpt_dir) if d.isdigit())
    if not steps:
        return None
    return os.path.join(ckpt_dir, f"{steps[-1]:012d}"), steps[-1]


def resolve_checkpoint(path: str) -> tuple[str, str, int]:
    """(run folder, checkpoint folder, step) named by path: a run folder (its newest
    checkpoint) or one checkpoint folder of a run, RUN/checkpoints/<step>, which picks an
    earlier checkpoint than the newest (e.g. the one a sweep over the run's checkpoints
    found best). ValueError names the path when it is neither."""
    path = os.path.abspath(path)  # orbax restores only from absolute paths
    parent = os.path.dirname(path)
    name = os.path.basename(path)
    if name.isdigit() and os.path.basename(parent) == "checkpoints" and os.path.isdir(path):
        run_dir = os.path.dirname(parent)
        if not os.path.isfile(os.path.join(run_dir, "config.json")):
            raise ValueError(f"checkpoint {path!r}: its run folder {run_dir!r} has no config.json")
        return run_dir, path, int(name)
    found = latest_checkpoint(path)
    if found is None:
        raise ValueError(f"no checkpoint under {path}/checkpoints (a run folder, or one of its "
                         "checkpoints/<step> folders, is expected)")
    return path, found[0], found[1]


def append_csv_row(path: str, row: dict) -> None:
    """Appends row to the CSV at path under the file's own header. A row with columns the
    header lacks (brax logs only episode/sps while no training episode has ended yet; a
    resumed run may log in another order) rewrites the file once with the union of the
    columns, old rows left blank in the new ones: no value is dropped or misaligned."""
    fields = None
    if os.path.exists(path):
        with open(path, newline="") as f:
            fields = next(csv.reader(f), None)
    if fields is None:
        fields = list(row)
        with open(path, "w", newline="") as f:
            csv.DictWriter(f, fieldnames=fields).writeheader()
    missing = [k for k in row if k not in fields]
    if missing:
        with open(path, newline="") as f:
            old_rows = list(csv.DictReader(f))
        fields = fields + missing
        tmp = path + ".tmp"
        with open(tmp, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=fields)
            writer.writeheader()
            # a half-written last line can carry more fields than the header (key None)
            writer.writerows({k: v for k, v in r.items() if k is not None} for r in old_rows)
        os.replace(tmp, path)
    with open(path, "a", newline="") as f:
        csv.DictWriter(f, fieldnames=fields).writerow(row)


class TimeBudgetReached(Exception):
    """Raised by the logger at the last evaluation before TrainConfig.max_train_s: the
    first whose next interval, as long as this one, would end past it."""


class _Logger:
    """metrics.csv (evaluations), train_metrics.csv (training episodes), TensorBoard, and a
    progress line with ETA. With `max_train_s`, raises TimeBudgetReached at the first
    evaluation from which one more interval as long as the last would end past it (brax
    calls policy_params_fn, our checkpoint, before progress_fn), so that the budget is a
    ceiling: a caller that kills the run a little after max_train_s (a GPU call's time
    limit) finds its summary written and its last checkpoint the one it stopped at."""

    def __init__(self, run_dir: str, total_steps: int, step_offset: int, verbose: bool = True,
                 max_train_s: float | None = None):
        self.run_dir, self.total, self.offset, self.verbose = run_dir, total_steps, step_offset, verbose
        self.max_train_s = max_train_s
        self.csv_path = os.path.join(run_dir, "metrics.csv")
        self.train_csv_path = os.path.join(run_dir, "train_metrics.csv")
        self.t0 = time.time()
        self.last = {"eval": (self.t0, step_offset), "train": (self.t0, step_offset)}
        self.train_level = None
        try:
            from tensorboardX import SummaryWriter

            self.tb = SummaryWriter(os.path.join(run_dir, "tb"))
        except ImportError:  # tensorboardX is a dependency; keep training if it is absent
            self.tb = None
        self.rows = []
        self.train_rows = []

    def __call__(self, step: int, metrics: dict):
        step = int(step) + self.offset
        kind = "train" if any(k.startswith("episode/") for k in metrics) else "eval"
        now = time.time()
        last_t, last_step = self.last[kind]
        rate = (step - last_step) / max(now - last_t, 1e-9)
        self.last[kind] = (now, step)
        row = {"step": step, "wall_s": now - self.t0, "steps_per_s": rate}
        # the gated loss's mask rides in the episode statistics but is a per-step flag
        row.update({k: float(v) for k, v in metrics.items() if k != f"episode/{gated_loss.MASK_KEY}"})
        (self.train_rows if kind == "train" else self.rows).append(row)
        append_csv_row(self.train_csv_path if kind == "train" else self.csv_path, row)
        if self.tb is not None:
            for k, v in row.items():
                if k != "step":
                    self.tb.add_scalar(k if kind == "eval" else f"train/{k}", v, step)
            self.tb.flush()
        if kind == "train":
            self.train_level = row.get("episode/level")
            return
        if self.verbose:
            self._print_progress(now, step, rate, row)
        # the next interval is taken to be as long as this one (the first, with its compiles,
        # is longer: the prediction errs towards stopping early)
        if (self.max_train_s is not None and step > self.offset
                and (now - self.t0) + (now - last_t) >= self.max_train_s):
            raise TimeBudgetReached(step)

    def close(self):
        # the writer keeps a thread and a multiprocessing queue alive until closed: a
        # script that trains several runs would otherwise collect them
        if self.tb is not None:
            self.tb.close()
            self.tb = None

    def _print_progress(self, now, step, rate, row):
        done = min(step / max(self.total, 1), 1.0)
        progressed = done - self.offset / max(self.total, 1)
        eta = f"{(now - self.t0) * (1 - done) / progressed / 60:.1f} min" if progressed > 0 else "-"
        key = {k: row.get(k) for k in ("eval/episode_reward", "eval/episode_plan_completed",
                                        "eval/episode_level")}
        text = " ".join(f"{k.split('/')[-1]}={v:.2f}" for k, v in key.items() if v is not None)
        if self.train_level is not None:
            text += f" train_level={self.train_level:.1f}"
        print(f"\r[train] {100 * done:5.1f}% step {step}/{self.total} {rate:.0f} steps/s "
              f"ETA {eta} {text}", end="", file=sys.stderr, flush=True)


def last_training_level(run_dir: str) -> int | None:
    """The training envs' mean curriculum level (brax's mean over the last 100 ended
    training episodes) in the newest row of run_dir's train_metrics.csv that has one,
    rounded half up; None when no row has a finite level."""
    path = os.path.join(run_dir, "train_metrics.csv")
    if not os.path.exists(path):
        return None
    levels = []
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            try:
                v = float(row.get("episode/level") or "nan")
            except ValueError:  # a half-written line of an interrupted run
                continue
            if math.isfinite(v):
                levels.append(v)
    return int(math.floor(levels[-1] + 0.5)) if levels else None


def resume_point(cfg: TrainConfig, run_dir: str) -> tuple[str, int]:
    """(newest checkpoint path, its step) of the run to continue with `cfg` (resolved);
    ValueError, starting "--resume", when there is none, the run was trained with another
    preset, or nothing is left to train. Reads only: nothing is written."""
    found = latest_checkpoint(run_dir)
    if found is None:
        raise ValueError(f"--resume: no checkpoint under {os.path.join(run_dir, 'checkpoints')!r} "
                         "(nothing to resume: drop --resume to start a new run)")
    config_path = os.path.join(run_dir, "config.json")
    try:
        with open(config_path) as f:
            saved = json.load(f)["train"]["preset"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"--resume: cannot read the run's preset from {config_path!r} "
                         f"({type(e).__name__}: {e})") from None
    if saved != cfg.preset:
        raise ValueError(f"--resume: {run_dir!r} was trained with --preset {saved}, "
                         f"not --preset {cfg.preset}")
    if found[1] >= cfg.num_timesteps:
        raise ValueError(f"--resume: the newest checkpoint of {run_dir!r} is at step {found[1]} >= "
                         f"--timesteps {cfg.num_timesteps}: nothing left to train "
                         "(pass a larger --timesteps)")
    return found


def train(cfg: TrainConfig, run_dir: str, resume: bool = False, progress=True):
    """Trains; returns (make_policy, params, summary dict)."""
    install_brax_shims()  # brax's PPO calls jax.device_put_replicated (gone from jax 0.10)
    from hrp4_mjx.rl.env import FootstepEnv

    cfg = cfg.resolved()
    cfg.check_batch(jax.local_device_count())
    env_cfg = cfg.env_config()
    run_dir = os.path.abspath(run_dir)  # orbax saves and restores only absolute paths
    # every resume problem is found before the run folder is created or its config rewritten
    restore, offset = resume_point(cfg, run_dir) if resume else (None, 0)
    if resume and cfg.init_from is None:  # keep where the run started from in its config
        with open(os.path.join(run_dir, "config.json")) as f:
            saved = json.load(f)["train"]
        if saved.get("init_from"):
            cfg = dataclasses.replace(cfg, init_from=saved["init_from"],
                                      init_gate_logit=saved.get("init_gate_logit", 0.0))
    os.makedirs(run_dir, exist_ok=True)
    resolved = {"train": dataclasses.asdict(cfg), "env": dataclasses.asdict(env_cfg)}
    with open(os.path.join(run_dir, "config.json"), "w") as f:
        json.dump(resolved, f, indent=2, default=str)

    remaining = cfg.num_timesteps - offset
    env = eval_env = FootstepEnv(env_cfg)
    resumed_level = None
    if resume and env_cfg.levels.curriculum:
        resumed_level = last_training_level(run_dir)
        if resumed_level is None:
            print(f"[train] --resume: no training level logged in {run_dir}/train_metrics.csv; "
                  f"the training envs restart at start_level = {env_cfg.levels.start_level}", file=sys.stderr)
        else:
            resumed_level = min(max(resumed_level, 0), env_cfg.levels.max_level)
            # same robot, controller and plan pool (so the same nominal L_des, whose
            # rollouts are not redone): only the curriculum's starting level differs
            env = FootstepEnv(env_cfg.replace(start_level=resumed_level),
                              controller=eval_env.ctrl,
                              desired_angular_momentum=eval_env.desired_angular_momentum)
    logger = _Logger(run_dir, cfg.num_timesteps, offset, verbose=progress, max_train_s=cfg.max_train_s)
    ckpt_root = os.path.join(run_dir, "checkpoints")
    newest = {}

    def save_params(step, make_policy, params):
        # named by the global step (brax counts the steps of this call only)
        save_checkpoint(ckpt_root, int(step) + offset, params)
        newest.update(make_policy=make_policy, params=params, step=int(step))

    init_params, init_step = None, None
    if cfg.init_from is not None and not resume:  # a resumed run restores its own checkpoint
        init_params, init_step = init_params_from(cfg.init_from, cfg, env_cfg)
    t0 = time.time()
    try:
        make_policy, params, _ = _run_ppo(cfg, env, eval_env, env_cfg, remaining, restore, offset, logger,
                                          save_params, init_params)
    except TimeBudgetReached:
        make_policy, params = newest["make_policy"], newest["params"]
    finally:
        logger.close()
    # what was trained is the newest checkpoint's step: brax rounds the run up to whole
    # training epochs (>= remaining), and a budget hit at the last evaluation has trained
    # everything already (not cut short)
    trained = newest["step"]
    stopped_by_budget = trained < remaining
    wall = time.time() - t0
    last = logger.rows[-1] if logger.rows else {}
    summary = {
        "preset": cfg.preset, "device": str(jax.devices()[0].device_kind),
        "num_envs": cfg.num_envs, "num_timesteps": cfg.num_timesteps, "resumed_from_step": offset,
        "initialised_from": (None if init_params is None
                             else {"path": os.path.abspath(cfg.init_from), "step": init_step}),
        "resumed_training_level": resumed_level,
        "trained_steps": trained, "final_step": offset + trained,
        "stopped_by_time_budget": stopped_by_budget, "max_train_s": cfg.max_train_s,
        "train_wall_s": wall, "steps_per_s": trained / wall,
        "final_eval": {k: v for k, v in last.items() if k.startswith("eval/")},
        # the training envs' own episodes over the last logging window (curriculum level,
        # success, reward): what the curriculum reached
        "final_training_episodes": ({k: v for k, v in logger.train_rows[-1].items()
                                     if k.startswith("episode/")} if logger.train_rows else {}),
    }
    with open(os.path.join(run_dir, "summary.json"), "w") as f:
        json.dump(summary, f, indent=2)
    if progress:
        print(file=sys.stderr)
    return make_policy, params, summary


# TrainConfig fields that brax's ppo.train takes under the same name, as they are
PPO_TRAIN_FIELDS = ("num_envs", "num_eval_envs", "batch_size", "num_minibatches", "unroll_length",
                    "num_updates_per_batch", "learning_rate", "entropy_cost", "discounting", "gae_lambda",
                    "clipping_epsilon", "reward_scaling", "normalize_observations", "num_evals", "run_evals",
                    "log_training_metrics", "training_metrics_steps")


def _run_ppo(cfg, env, eval_env, env_cfg, remaining, restore, offset, logger, save_params, init_params=None):
    from hrp4_mjx.rl.env import wrap_for_training

    gated = cfg.policy_loss_on_gated_steps
    # brax builds its loss inside ppo.train: the patch holds for the whole call
    with gated_loss.patched_brax_loss() if gated else contextlib.nullcontext():
        return ppo.train(
            environment=env,
            num_timesteps=remaining,
            episode_length=env_cfg.max_agent_steps,
            wrap_env_fn=functools.partial(wrap_for_training, loss_mask=gated),
            eval_env=eval_env,
            **{name: getattr(cfg, name) for name in PPO_TRAIN_FIELDS},
            seed=cfg.seed + offset,  # a resumed run does not replay the same randomness
            network_factory=network_factory(env_cfg, cfg.zero_action_layer, cfg.exploration_std_scale,
                                            cfg.action_layer_bias, cfg.mirror_symmetric),
            restore_checkpoint_path=restore,
            restore_params=init_params,  # brax: these override restore_checkpoint_path (never both here)
            progress_fn=logger,
            policy_params_fn=save_params,
        )


def init_params_from(source_dir: str, cfg: TrainConfig, env_cfg: EnvConfig):
    """((normalizer, policy, value) params, source step): the starting point of a new run of
    `cfg` taken from the newest checkpoint of `source_dir` (a run or agent folder).

    The observation must be the same (size and normalisation) and so must the continuous
    action (its entries); hidden layers, the value network and the normaliser's statistics
    are copied as they are. The action layer's Gaussian columns [loc, scale_raw] are
    copied; where this run's policy has a gate and the source has none (a standard agent
    into a hybrid), the gate's column gets zero weights and, with action_layer_bias, the
    bias cfg.init_gate_logit, so that the hybrid starts as the source agent acting with
    p(act) = sigmoid(init_gate_logit) everywhere.

    A source with the step-timing action into a run without it (approach3_timing into the
    report's approach3): the timing's observation entries (0 in a run that never changes a
    swing) are dropped from every frame, their normalised value at 0 folded into the first
    layers' biases, and the timing's loc and scale columns dropped, so the new run starts as
    the source agent would walk with its timing held at the nominal one.

    A source without the floor-tilt observation into a run with it: the new entries get
    zero weights in the first layers (the run starts as the source agent) and normaliser
    statistics of mean 0 and std FLOOR_TILT_PRIOR_STD.

    ValueError, starting "init_from", names what does not match."""
    import numpy as np

    from hrp4_mjx.rl.env import FootstepEnv, action_layout
    from hrp4_mjx.rl.observation import observation_layout

    where = f"init_from {source_dir!r}"
    try:
        src_cfg, _, src_params, src_step = load_networks(source_dir)
        with open(os.path.join(os.path.abspath(source_dir), "config.json")) as f:
            src_train = json.load(f)["train"]
    except (OSError, ValueError, KeyError) as e:
        raise ValueError(f"{where}: cannot load its newest checkpoint ({type(e).__name__}: {e})") from None
    drop_timing = bool(src_cfg.action.step_timing_bound) and not env_cfg.action.step_timing_bound
    src_layout, dst_layout = observation_layout(src_cfg), observation_layout(env_cfg)
    # for each of this run's observation entries, the source's entry it reads (-1: a new
    # floor-tilt entry, which the source never saw)
    src_of_dst = _observation_entries(src_layout, dst_layout, drop_timing)
    if src_of_dst is None:
        raise ValueError(f"{where}: its observation has {src_layout.size} entries and this run's "
                         f"{dst_layout.size} ({src_layout.frame_stack} frames of {list(src_layout.names)} "
                         f"there, {dst_layout.frame_stack} of {list(dst_layout.names)} here: frame_stack and "
                         "the observation's flags must match; only the step-timing entries may be dropped "
                         "and the floor tilt added)")
    src_mirror = bool(src_train.get("mirror_symmetric", False))
    if src_mirror != cfg.mirror_symmetric:
        # the weights carry over, but a mirror-symmetric policy averages the network with its
        # mirror image, so switching the mirror changes the policy the run starts from
        print(f"[train] warning: {where}: mirror_symmetric differs ({src_mirror} there, "
              f"{cfg.mirror_symmetric} here): the run starts from the source's weights, not "
              "from its policy", file=sys.stderr)
    src_normalize = bool(src_train.get("normalize_observations", True))
    if src_normalize != cfg.normalize_observations:
        raise ValueError(f"{where}: normalize_observations differs ({src_normalize} there, "
                         f"{cfg.normalize_observations} here)")

    def continuous(c):
        return [name for name in action_layout(c) if name != "gate"]

    src_cont, dst_cont = continuous(src_cfg), continuous(env_cfg)
    if [n for n in src_cont if not (drop_timing and n == "timing")] != dst_cont:
        raise ValueError(f"{where}: its continuous action has {len(src_cont)} entries and this run's "
                         f"{len(dst_cont)} ({src_cont} there, {dst_cont} here: the preset's "
                         "displacement, xi and step-timing entries must match)")
    # the source's action-layer columns that become this run's [loc..., scale_raw...]
    gauss_cols = [src_cont.index(n) for n in dst_cont]
    gauss_cols = gauss_cols + [len(src_cont) + i for i in gauss_cols]
    normalizer = src_params[0]
    # the normalised value of each dropped input at 0 (0 for the kept ones), folded into the
    # first layers' biases by _remap_inputs
    dropped_at_zero = np.zeros(src_layout.size, np.float32)
    dropped = np.setdiff1d(np.arange(src_layout.size), src_of_dst)
    if src_normalize and len(dropped):
        mean, std = np.asarray(normalizer.mean), np.asarray(normalizer.std)
        dropped_at_zero[dropped] = -mean[dropped] / std[dropped]
    if not np.array_equal(src_of_dst, np.arange(src_layout.size)):  # as _remap_inputs decides
        # brax keeps the statistics (of the observation's size) with or without normalisation
        normalizer = _remap_normalizer(normalizer, src_of_dst)
    sizes = FootstepEnv.sizes_only(env_cfg)
    nets = network_factory(env_cfg, action_layer_bias=cfg.action_layer_bias)(
        sizes["observation_size"], sizes["action_size"])
    fresh = nets.policy_network.init(jax.random.PRNGKey(cfg.seed))
    policy = _copy_policy(_remap_inputs(src_params[1], src_of_dst, dropped_at_zero), fresh, gauss_cols,
                          src_cfg.action.gate, env_cfg.action.gate, cfg.init_gate_logit, where)
    value = _remap_inputs(src_params[2], src_of_dst, dropped_at_zero)
    return (normalizer, policy, value), src_step


def _observation_entries(src_layout, dst_layout, drop_timing: bool):
    """(dst_layout.size,) int: the source entry each of this run's observation entries
    reads, frame by frame and block by block; -1 for a floor-tilt block the source lacks.
    None where the layouts do not match that way (another block missing or extra, other
    block sizes or frame stacks, step-timing entries dropped without drop_timing)."""
    import numpy as np

    src_sizes, dst_sizes = dict(src_layout.fields), dict(dst_layout.fields)
    extra = set(src_sizes) - set(dst_sizes)
    droppable = {"step_timing"} if drop_timing else set()
    if (src_layout.frame_stack != dst_layout.frame_stack or extra - droppable
            or any(src_sizes.get(n, dst_sizes[n]) != dst_sizes[n] for n in dst_sizes)
            or set(dst_sizes) - set(src_sizes) - {"floor_tilt"}):
        return None
    entries = []
    for frame in range(dst_layout.frame_stack):
        for name in dst_layout.names:
            if name in src_sizes:
                entries.extend(range(src_layout.size)[src_layout.slice(name, frame)])
            else:
                entries.extend([-1] * dst_sizes[name])
    return np.asarray(entries, np.int64)


# the observation normaliser's std of a floor-tilt entry added by init_from, before the
# running statistics move it: sin(3 deg), Sim 3's tilt, so that the normalised entry is
# about +-1 on the training slopes (brax's running statistics of a long-trained source hold
# a count of millions of observations, so a new entry's statistics barely move from there)
FLOOR_TILT_PRIOR_STD = 0.05


def _remap_normalizer(normalizer, src_of_dst):
    """The source's running statistics in this run's entries (src_of_dst as returned by
    _observation_entries): copied where read, mean 0 and std FLOOR_TILT_PRIOR_STD for a
    new entry (its summed variance that std squared times the count)."""
    import numpy as np

    count = normalizer.count
    count = float(count.hi) * 2.0**32 + float(count.lo) if hasattr(count, "hi") else float(count)
    new = src_of_dst < 0
    read = np.where(new, 0, src_of_dst)
    prior = {"mean": 0.0, "std": FLOOR_TILT_PRIOR_STD, "summed_variance": FLOOR_TILT_PRIOR_STD ** 2 * count}

    def remapped(k):
        return np.where(new, prior[k], np.asarray(getattr(normalizer, k))[read]).astype(np.float32)

    return normalizer.replace(**{k: jax.numpy.asarray(remapped(k))
                                 for k in ("mean", "std", "summed_variance")})


def _remap_inputs(net, src_of_dst, dropped_at_zero):
    """`net`'s params with its first layer reading this run's inputs: row i of the new
    kernel is the source's row src_of_dst[i] (zeros for a new entry, -1, so that it
    changes nothing at the start); the dropped inputs are held at their normalised value
    dropped_at_zero (0 for kept inputs) through the bias."""
    import numpy as np

    first = {k: np.asarray(v) for k, v in net["params"]["hidden_0"].items()}
    if np.array_equal(src_of_dst, np.arange(first["kernel"].shape[0])):
        return net
    kernel = np.where((src_of_dst >= 0)[:, None], first["kernel"][np.maximum(src_of_dst, 0)], 0.0)
    first = {"kernel": kernel.astype(np.float32), "bias": first["bias"] + dropped_at_zero @ first["kernel"]}
    return {**net, "params": {**net["params"],
                              "hidden_0": {k: jax.numpy.asarray(v) for k, v in first.items()}}}


def _copy_policy(src, fresh, gauss_cols, src_gate: bool, dst_gate: bool, gate_logit: float, where: str):
    """`fresh` (this run's initial policy params, the tree brax's optimiser state is built
    on) with the values of `src` (see init_params_from; its inputs already this run's);
    gauss_cols: the source's action-layer columns of this run's [loc..., scale_raw...]."""
    import numpy as np

    src_layers, dst_layers = src["params"], fresh["params"]
    if sorted(src_layers) != sorted(dst_layers):
        raise ValueError(f"{where}: its policy has layers {sorted(src_layers)}, "
                         f"this run's {sorted(dst_layers)}")
    last = f"hidden_{len(dst_layers) - 1}"
    n_gauss = len(gauss_cols)
    out = {}
    for name, layer in dst_layers.items():
        s = {k: np.asarray(v) for k, v in src_layers[name].items()}
        d = {k: np.asarray(v) for k, v in layer.items()}
        if name != last:
            for k in d:
                if k not in s or s[k].shape != d[k].shape:
                    raise ValueError(f"{where}: policy layer {name}/{k} is "
                                     f"{s[k].shape if k in s else 'absent'} there, {d[k].shape} here")
            out[name] = {k: jax.numpy.asarray(s[k]) for k in d}
            continue
        if "bias" in s and "bias" not in d and np.any(s["bias"]):
            raise ValueError(f"{where}: its action layer has a bias and this run's none "
                             "(set action_layer_bias=True)")
        # the columns both layers have: [loc, scale_raw(, gate)], the gate last in both
        cols = list(gauss_cols) + ([s["kernel"].shape[1] - 1] if src_gate and dst_gate else [])
        kernel = np.zeros_like(d["kernel"])
        kernel[:, :len(cols)] = s["kernel"][:, cols]
        new = {"kernel": kernel}
        if "bias" in d:
            bias = np.zeros_like(d["bias"])
            if "bias" in s:
                bias[:len(cols)] = s["bias"][cols]
            if dst_gate and not src_gate:
                bias[n_gauss] = gate_logit
            new["bias"] = bias
        out[name] = {k: jax.numpy.asarray(v) for k, v in new.items()}
    return {**fresh, "params": out}


def save_checkpoint(root: str, step: int, params) -> str:
    """Orbax checkpoint of (normalizer, policy, value) params at root/<step:012d>, the
    layout brax's `checkpoint.load` and ppo.train's `restore_checkpoint_path` read.
    Written to a temporary name and renamed, so an interruption never leaves a
    half-written newest checkpoint."""
    from flax.training import orbax_utils
    from orbax import checkpoint as ocp

    path = os.path.join(os.path.abspath(root), f"{step:012d}")
    tmp = path + ".tmp"
    ocp.PyTreeCheckpointer().save(tmp, params, force=True,
                                  save_args=orbax_utils.save_args_from_target(params))
    if os.path.exists(path):
        import shutil

        shutil.rmtree(path)
    os.replace(tmp, path)
    return path


def load_networks(run_dir: str, exploration_std_scale: float | None = None):
    """(env_cfg, networks, params, step) from a run's newest checkpoint, or from the
    checkpoint folder run_dir names (RUN/checkpoints/<step>; resolve_checkpoint).
    exploration_std_scale: the sampled policy's std scale in place of the run's own
    (None: the run's), e.g. to measure what the noise of another scale costs.

    brax 0.14.2's `checkpoint.load_policy` fails for stock configs, so the networks are
    rebuilt from the run's config.json (its env config nested, or flat as run folders
    written before the sub-configs have it) with the same factory, and the parameters
    (normalizer, policy, value) are restored with orbax through brax's `checkpoint.load`.
    """
    run_dir, ckpt_path, step = resolve_checkpoint(run_dir)
    with open(os.path.join(run_dir, "config.json")) as f:
        saved = json.load(f)
    env_cfg = env_config_from_dict(saved["env"])  # nested, or flat (run folders before the split)
    from hrp4_mjx.rl.env import FootstepEnv

    env = FootstepEnv.sizes_only(env_cfg)
    preprocess = running_statistics.normalize if saved["train"]["normalize_observations"] else (
        lambda x, y: x)
    # the std scale matters to sampled actions only; run folders before it had 1
    std_scale = saved["train"].get("exploration_std_scale", 1.0)
    if exploration_std_scale is not None:
        reason = positive(exploration_std_scale)  # the rule TrainConfig's own scale obeys
        if reason:
            raise ValueError(f"exploration_std_scale = {exploration_std_scale!r}: {reason}")
        std_scale = float(exploration_std_scale)
    networks = network_factory(env_cfg, exploration_std_scale=std_scale,
                               action_layer_bias=saved["train"].get("action_layer_bias", False),
                               mirror_symmetric=saved["train"].get("mirror_symmetric", False))(
        env["observation_size"], env["action_size"], preprocess_observations_fn=preprocess)
    params = brax_checkpoint.load(ckpt_path)
    return env_cfg, networks, params, step


def load_policy(run_dir: str, deterministic: bool = True):
    """(policy_fn(obs, key) -> (action, extras), params) from a run's newest checkpoint."""
    _, networks, params, _ = load_networks(run_dir)
    make_policy = ppo_networks.make_inference_fn(networks)
    return make_policy(params, deterministic=deterministic), params
