"""Curriculum levelling over hand-written episode outcomes, bounds, curriculum off,
disturbance-range scaling, plan sampling (never a validation plan), vmap."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hrp4_mjx.rl.curriculum import (
    PLAN_POOL,
    CurriculumState,
    init_curriculum,
    plan_pool,
    push_force_range,
    sample_plan_index,
    slope_range,
    update_curriculum,
)
from hrp4_mjx.rl.env_config import TRAINING_PLANS, VALIDATION_PLANS, make_env_config

CFG = make_env_config()
update = jax.jit(update_curriculum, static_argnums=0)

# episode outcomes: C = completed, F = failed (terminated), T = truncated by max steps,
# N = episode still running (no end this step)
OUTCOME = {"C": (True, False), "F": (False, True), "T": (False, False), "N": (False, False)}


def run(cfg, outcomes, state=None):
    state = init_curriculum(cfg) if state is None else state
    trace = []
    for o in outcomes:
        completed, terminated = OUTCOME[o]
        state = update(cfg, state, jnp.asarray(completed), jnp.asarray(terminated))
        assert state.level.dtype == jnp.int32 and state.experience.dtype == jnp.int32
        trace.append((int(state.level), int(state.experience)))
    return state, trace


def test_init():
    s = init_curriculum(CFG)
    assert (int(s.level), int(s.experience)) == (20, 0)


def test_level_up_and_down_sequence():
    _, trace = run(CFG, "CCTCNCFFCCFFFFFFFFFFFCCC")
    assert trace == [
        (20, 2), (20, 4), (20, 4),  # T: truncation without completion changes nothing
        (21, 0),  # 4 + 2 = 6 >= 6: level up, experience reset
        (21, 0),  # N: no episode end
        (21, 2), (21, 1), (21, 0), (21, 2), (21, 4), (21, 3), (21, 2), (21, 1), (21, 0),
        (21, -1), (21, -2), (21, -3), (21, -4), (21, -5),
        (20, 0),  # -6 <= -6: level down, experience reset
        (20, -1),
        (20, 1), (20, 3), (20, 5),
    ]


def test_both_flags_counts_as_failure():
    s, _ = run(CFG, "CC")
    s = update(CFG, s, jnp.asarray(True), jnp.asarray(True))
    assert (int(s.level), int(s.experience)) == (20, 3)


def test_clipped_at_max_level():
    cfg = make_env_config(start_level=100, max_level=100)
    _, trace = run(cfg, "CCCC")
    assert trace == [(100, 2), (100, 4), (100, 0), (100, 2)]  # no level 101; experience reset


def test_clipped_at_zero():
    cfg = make_env_config(start_level=0)
    _, trace = run(cfg, "FFFFFFF")
    assert trace == [(0, -1), (0, -2), (0, -3), (0, -4), (0, -5), (0, 0), (0, -1)]


def test_custom_experience_constants():
    cfg = make_env_config(start_level=5, level_up_experience=3, experience_completed=3,
                          experience_failed=-2)
    _, trace = run(cfg, "CFFC")
    assert trace == [(6, 0), (6, -2), (5, 0), (6, 0)]


def test_curriculum_off():
    cfg = make_env_config(curriculum=False, start_level=33)
    _, trace = run(cfg, "CCCCFFFFFFFF")
    assert trace == [(33, 0)] * 12


@pytest.mark.parametrize("level, lo, hi", [(0, 0.0, 0.0), (20, 0.012, 0.024), (26, 0.0156, 0.0312),
                                           (50, 0.03, 0.06), (100, 0.06, 0.12)])
def test_slope_range(level, lo, hi):
    a, b = jax.jit(slope_range, static_argnums=1)(jnp.asarray(level, jnp.int32), CFG)
    assert float(a) == pytest.approx(lo, abs=1e-7) and float(b) == pytest.approx(hi, abs=1e-7)


@pytest.mark.parametrize("level, lo, hi", [(0, 0.0, 0.0), (15, 25.0, 75.0), (20, 100 / 3, 100.0),
                                           (30, 50.0, 150.0), (80, 50.0, 150.0)])
def test_push_force_range(level, lo, hi):
    a, b = jax.jit(push_force_range, static_argnums=1)(jnp.asarray(level, jnp.int32), CFG)
    assert float(a) == pytest.approx(lo, rel=1e-6) and float(b) == pytest.approx(hi, rel=1e-6)


def test_ranges_zero_without_disturbances():
    cfg = make_env_config(disturbances=False)
    for fn in (slope_range, push_force_range):
        lo, hi = fn(jnp.asarray(60), cfg)
        assert float(lo) == 0.0 and float(hi) == 0.0


def test_plan_pool_has_no_validation_plans():
    assert PLAN_POOL == ("straight",) + TRAINING_PLANS
    assert plan_pool(CFG) == PLAN_POOL
    assert not set(PLAN_POOL) & set(VALIDATION_PLANS)
    with pytest.raises(ValueError):  # the config itself refuses them
        make_env_config(training_plans=("forward", "sine"))


def _draw(level, n, seed=0):
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    levels = jnp.full((n,), level, jnp.int32)
    return np.asarray(jax.jit(jax.vmap(sample_plan_index, in_axes=(0, 0, None)), static_argnums=2)(
        keys, levels, CFG))


def test_plan_sampling_below_pool_level():
    for level in (0, 20, 25):
        idx = _draw(level, 2000)
        assert (idx == 0).all()
    assert PLAN_POOL[0] == "straight"


def test_plan_sampling_from_pool_level():
    n = 20000
    for level in (26, 60):
        idx = _draw(level, n, seed=level)
        assert idx.min() >= 1 and idx.max() <= len(TRAINING_PLANS)  # never the default plan
        names = {PLAN_POOL[i] for i in idx}
        assert names == set(TRAINING_PLANS) and not names & set(VALIDATION_PLANS)
        freq = np.bincount(idx, minlength=len(PLAN_POOL))[1:] / n
        # uniform: 0.2 each, binomial std ~0.0028 -> 5 sigma
        np.testing.assert_allclose(freq, 1 / len(TRAINING_PLANS), atol=0.014)


def test_vmap_equals_per_env():
    levels = jnp.array([0, 20, 21, 99, 100, 5], jnp.int32)
    exps = jnp.array([-5, 4, 5, 0, 5, -3], jnp.int32)
    completed = jnp.array([False, True, False, True, True, False])
    terminated = jnp.array([True, False, False, False, False, True])
    batch = CurriculumState(level=levels, experience=exps)
    out = jax.jit(jax.vmap(update_curriculum, in_axes=(None, 0, 0, 0)), static_argnums=0)(
        CFG, batch, completed, terminated)
    for i in range(len(levels)):
        s = update(CFG, CurriculumState(levels[i], exps[i]), completed[i], terminated[i])
        assert (int(out.level[i]), int(out.experience[i])) == (int(s.level), int(s.experience))
    assert out.level.tolist() == [0, 21, 21, 99, 100, 5]
    assert out.experience.tolist() == [0, 0, 5, 2, 0, -4]
    lo, hi = jax.vmap(push_force_range, in_axes=(0, None))(levels, CFG)
    for i in range(len(levels)):
        a, b = push_force_range(levels[i], CFG)
        assert float(lo[i]) == pytest.approx(float(a)) and float(hi[i]) == pytest.approx(float(b))
