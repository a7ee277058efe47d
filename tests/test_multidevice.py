"""Multi-device training (issue 7): brax's PPO pmaps over every local device and splits the
global batch across them. A tiny run on 2 forced CPU host devices, in a subprocess (the
device count is fixed when jax is first imported, and the test session has imported it).

The worker is this file run as a script. It records, without changing what brax computes:
  * every `jax.pmap` brax builds: the per-device argument shapes seen while tracing and the
    global (device-stacked) shapes it is called with, and the env state the training epoch
    returns;
  * every replicated tree brax hands to `_unpmap` (brax's device-0 slice, taken before
    evaluations, `policy_params_fn` and the return): the full arrays with their device axis.
The test asserts on those records.
"""

from __future__ import annotations

import functools
import os
import pickle
import subprocess
import sys
import time

import pytest

DEVICES = 2
TINY = dict(num_envs=4, batch_size=4, num_minibatches=2, unroll_length=5, num_updates_per_batch=1,
            num_evals=3, num_eval_envs=2)
# env steps per training step = batch_size * unroll_length * num_minibatches = 40; num_evals=3 ->
# 2 training epochs of ceil(80 / (2 * 40)) = 1 training step each (2 minibatch updates per step)
STEPS = 80
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CACHE = os.path.join(ROOT, ".jax_cache")  # the conftest's persistent compilation cache
# the worker compiles brax's pmapped training epoch and evaluator cold on a clean checkout:
# 161-242 s on two CI machines, over 540 s on a third while the other test worker shared its
# 2 cores; the bound is for a hung compile, not a benchmark
WORKER_TIMEOUT_S = 1800


def _worker(out_path: str, run_dir: str) -> None:
    import jax

    jax.config.update("jax_compilation_cache_dir", CACHE)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    import numpy as np

    from hrp4_mjx.rl import training

    ppo = training.ppo  # brax.training.agents.ppo.train, the module ppo.train runs in
    rec = {"local_device_count": jax.local_device_count(), "pmaps": [], "unpmap": [], "epoch_out": []}

    def shapes(tree):
        return [tuple(leaf.shape) for leaf in jax.tree_util.tree_leaves(tree)]

    def obs_shape(args):
        return [tuple(a.obs.shape) for a in args if hasattr(a, "obs") and hasattr(a.obs, "shape")]

    real_pmap = jax.pmap

    def recording_pmap(fun, *args, **kwargs):
        name = getattr(fun, "__name__", type(fun).__name__)
        entry = {"name": name, "traced_obs": [], "called_obs": [], "called_leading": []}
        rec["pmaps"].append(entry)

        @functools.wraps(fun)
        def traced(*a, **kw):  # runs at trace time: the per-device shapes
            entry["traced_obs"].append(obs_shape(a))
            return fun(*a, **kw)

        mapped = real_pmap(traced, *args, **kwargs)

        def call(*a, **kw):  # the global arrays, stacked over devices
            entry["called_obs"].append(obs_shape(a))
            entry["called_leading"].append(sorted({s[0] for s in shapes(a) if s}))
            out = mapped(*a, **kw)
            if name == "training_epoch":  # (training_state, env_state, metrics); copied before donation
                rec["epoch_out"].append(np.asarray(out[1].obs))
            return out

        return call

    real_unpmap = ppo._unpmap

    def recording_unpmap(tree):
        leaves = jax.tree_util.tree_leaves(tree)
        rec["unpmap"].append({
            "is_params": isinstance(tree, tuple) and len(tree) == 3,
            "arrays": [np.asarray(x) for x in leaves],
            "devices": [sorted(str(s.device) for s in x.addressable_shards) for x in leaves],
        })
        return real_unpmap(tree)

    jax.pmap = recording_pmap
    ppo._unpmap = recording_unpmap
    cfg = training.TrainConfig(preset="approach3", num_timesteps=STEPS,
                               env_overrides=(("disturbances", False), ("max_agent_steps", 60)), **TINY)
    t0 = time.time()
    _, params, summary = training.train(cfg, run_dir, progress=False)
    rec["train_wall_s"] = time.time() - t0
    rec["returned"] = [np.asarray(x) for x in jax.tree_util.tree_leaves(params)]
    count = params[0].count  # brax's UInt64 (hi, lo) pair
    rec["returned_count"] = int(count.to_numpy() if hasattr(count, "to_numpy") else np.asarray(count))
    rec["summary"] = summary
    with open(out_path, "wb") as f:
        pickle.dump(rec, f)


@pytest.fixture(scope="module")
def record(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("multidevice")
    out = str(tmp / "record.pkl")
    env = dict(os.environ)
    env["JAX_PLATFORMS"] = "cpu"
    flag = f"--xla_force_host_platform_device_count={DEVICES}"
    env["XLA_FLAGS"] = f"{env.get('XLA_FLAGS', '')} {flag}".strip()
    env["PYTHONPATH"] = os.pathsep.join(p for p in (ROOT, env.get("PYTHONPATH")) if p)
    t0 = time.time()
    proc = subprocess.run([sys.executable, os.path.abspath(__file__), out, str(tmp / "run")], cwd=ROOT,
                          env=env, capture_output=True, text=True, timeout=WORKER_TIMEOUT_S)
    wall = time.time() - t0
    assert proc.returncode == 0, f"worker failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-6000:]}"
    with open(out, "rb") as f:
        rec = pickle.load(f)
    print(f"\n[multidevice] worker wall {wall:.1f} s, of which train() {rec['train_wall_s']:.1f} s")
    return rec


def _epoch(rec):
    epochs = [p for p in rec["pmaps"] if p["name"] == "training_epoch"]
    assert len(epochs) == 1, [p["name"] for p in rec["pmaps"]]
    return epochs[0]


@pytest.mark.timeout(WORKER_TIMEOUT_S + 120)
def test_training_ran_pmapped_over_both_devices(record):
    assert record["local_device_count"] == DEVICES
    epoch = _epoch(record)
    # 2 evaluation intervals after the initial evaluation -> 2 pmapped epochs, every argument
    # stacked over the 2 devices (training state, env state, per-device keys)
    assert len(epoch["called_leading"]) == 2
    assert all(lead == [DEVICES] for lead in epoch["called_leading"])
    reset = [p for p in record["pmaps"] if p["name"] == "reset"]
    assert reset and reset[0]["called_leading"] == [[DEVICES]]
    assert record["summary"]["num_envs"] == TINY["num_envs"]


@pytest.mark.timeout(WORKER_TIMEOUT_S + 120)
def test_global_batch_is_split_across_devices(record):
    epoch = _epoch(record)
    per_device = TINY["num_envs"] // DEVICES
    (global_obs,) = epoch["called_obs"][0]
    (traced_obs,) = epoch["traced_obs"][0]  # the shape one device's program sees
    assert global_obs[:2] == (DEVICES, per_device)
    assert traced_obs[0] == per_device and traced_obs[1:] == global_obs[2:]
    # the two devices roll out different environments (their own keys): the env states differ,
    # so the identical parameters below come from all-reduced gradients, not duplicated data
    final_obs = record["epoch_out"][-1]
    assert final_obs.shape[:2] == (DEVICES, per_device)
    assert not (final_obs[0] == final_obs[1]).all()


@pytest.mark.timeout(WORKER_TIMEOUT_S + 120)
def test_parameters_stay_identical_across_devices(record):
    snaps = [u for u in record["unpmap"] if u["is_params"]]
    # initial evaluation + initial policy_params_fn, 2 x (policy_params_fn after each epoch), return
    assert len(snaps) >= 4
    for i, snap in enumerate(snaps):
        for j, (arr, devs) in enumerate(zip(snap["arrays"], snap["devices"], strict=True)):
            assert arr.shape[0] == DEVICES and len(set(devs)) == DEVICES, (i, j, arr.shape, devs)
            # bit-identical replicas, normaliser state included
            assert (arr[0] == arr[1]).all(), f"snapshot {i}, leaf {j}: max |d0 - d1| = " \
                f"{abs(arr[0].astype(float) - arr[1].astype(float)).max()}"
    first, last = snaps[0]["arrays"], snaps[-1]["arrays"]
    assert len(first) == len(last) == len(record["returned"])
    # brax returns device 0's slice of the final replicated state
    for arr, ret in zip(last, record["returned"], strict=True):
        assert arr.shape[1:] == ret.shape and (arr[0] == ret).all()
    # training happened: the weights moved (policy and value networks are leaves after the normaliser)
    changed = [not (a == b).all() for a, b in zip(first, last, strict=True)]
    assert sum(changed) >= len(changed) // 2, changed
    # the observation normaliser saw both devices' data: its count is the global number of env steps
    assert record["returned_count"] == STEPS


if __name__ == "__main__":
    _worker(sys.argv[1], sys.argv[2])
