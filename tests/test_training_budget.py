"""Training under a wall-clock budget (TrainConfig.max_train_s): tiny PPO runs on the CPU
that stop at the budget, with and without brax's evaluations, and the logger's stopping
rule on a fake clock.
A module of its own so that its runs compile on the other test worker (test_training.py
is the suite's longest module)."""

import csv
import os

import jax
import numpy as np
import pytest
from test_training import _cfg

from hrp4_mjx.rl import training


def test_time_budget_stops_cleanly_at_an_evaluation(tmp_path):
    """max_train_s: the run stops at the first evaluation past the budget, with that
    evaluation's checkpoint as its result and a summary that says so."""
    run = str(tmp_path / "budget")
    _, params, summary = training.train(_cfg("approach3", 400, max_train_s=1e-3), run, progress=False)
    assert summary["stopped_by_time_budget"] is True
    # num_evals=3 over 400 steps: the first evaluation after step 0 is at half the run
    assert 0 < summary["trained_steps"] < 400 and summary["final_step"] == summary["trained_steps"]
    ckpts = sorted(int(c) for c in os.listdir(os.path.join(run, "checkpoints")))
    assert ckpts[-1] == summary["trained_steps"]
    _, restored = training.load_policy(run)
    np.testing.assert_array_equal(jax.tree.leaves(restored)[0], jax.tree.leaves(params)[0])


def test_without_evaluations_the_run_checkpoints_and_stops_on_budget(tmp_path):
    """run_evals=False: no brax evaluation runs (no eval/* column anywhere), yet every
    interval still writes its checkpoint and the time budget still stops the run."""
    run = str(tmp_path / "no_evals")
    _, params, summary = training.train(_cfg("approach3", 400, max_train_s=1e-3, run_evals=False), run,
                                        progress=False)
    assert summary["stopped_by_time_budget"] is True
    assert 0 < summary["trained_steps"] < 400
    assert summary["final_eval"] == {}
    ckpts = sorted(int(c) for c in os.listdir(os.path.join(run, "checkpoints")))
    assert ckpts == [0, summary["trained_steps"]]
    with open(os.path.join(run, "metrics.csv"), newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 1 and "training/sps" in rows[0]
    assert not any(k.startswith("eval/") for k in rows[0])
    _, restored = training.load_policy(run)
    np.testing.assert_array_equal(jax.tree.leaves(restored)[0], jax.tree.leaves(params)[0])


def test_budget_stops_before_an_interval_that_would_pass_it(tmp_path, monkeypatch):
    """The budget is a ceiling: with 100 s intervals and a 250 s budget the run stops at the
    evaluation at 200 s (one more interval would end at 300 s), not at the first one past
    250 s; training episodes' rows never stop it."""
    clock = [1000.0]
    monkeypatch.setattr(training.time, "time", lambda: clock[0])
    log = training._Logger(str(tmp_path), total_steps=10_000, step_offset=0, verbose=False,
                           max_train_s=250.0)
    try:
        clock[0] = 1100.0
        log(1000, {"eval/episode_reward": 1.0})  # 100 s + 100 s < 250 s: goes on
        clock[0] = 1150.0
        log(1500, {"episode/length": 5.0})  # a training row: never the stopping point
        clock[0] = 1200.0
        with pytest.raises(training.TimeBudgetReached) as stop:
            log(2000, {"eval/episode_reward": 1.0})  # 200 s + 100 s >= 250 s
        assert stop.value.args == (2000,)
    finally:
        log.close()


def test_bad_time_budget_is_rejected():
    with pytest.raises(ValueError, match=r"TrainConfig.max_train_s = -5: must be None \(no budget\)"):
        training.TrainConfig(max_train_s=-5)
    with pytest.raises(ValueError, match="TrainConfig.max_train_s = True"):
        training.TrainConfig(max_train_s=True)
    with pytest.raises(ValueError, match="TrainConfig.training_metrics_steps = 0"):
        training.TrainConfig(training_metrics_steps=0)
