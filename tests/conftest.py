"""Shared test set-up: CPU only, a persistent compilation cache (compiles of MJX code are
tens of seconds on a CPU; the cache makes re-runs cheap and lets one module reuse what
another compiled), compiled code freed after every module, and the slowest modules first.
"""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import pytest  # noqa: E402

# compiled code freed after every module: a session that keeps all it compiles passes
# Linux's cap on memory mappings near its end and dies with SIGSEGV (compat.py)
from hrp4_mjx.compat import free_compiled_code  # noqa: E402

_cache = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), ".jax_cache")
jax.config.update("jax_compilation_cache_dir", _cache)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


@pytest.fixture(autouse=True, scope="module")
def _free_compiled_code_after_module():
    yield
    free_compiled_code()


# modules whose every test trains (a PPO loop is ~4,000 mappings): freed after each test
FREE_AFTER_EACH_TEST = ("test_training.py", "test_training_budget.py")


@pytest.fixture(autouse=True)
def _free_compiled_code_after_training_test(request):
    yield
    if os.path.basename(str(request.node.fspath)) in FREE_AFTER_EACH_TEST:
        free_compiled_code()


# Longest first (measured on a cold cache, 2 cores): with `-n 2 --dist loadfile` a module
# runs whole on one worker, and starting the long ones first keeps them off the end.
SLOW_MODULES = ("test_training.py", "test_multidevice.py", "test_env.py", "test_training_budget.py",
                "test_oracle.py", "test_walk.py", "test_gravity.py", "test_evaluate.py")


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(SLOW_MODULES)}
    items.sort(key=lambda item: rank.get(os.path.basename(str(item.fspath)), len(SLOW_MODULES)))
