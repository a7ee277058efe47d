"""Shared test set-up: CPU only, a persistent compilation cache (compiles of MJX code are
tens of seconds on a CPU; the cache makes re-runs cheap and lets one module reuse what
another compiled), compiled code freed after every module, and the slowest modules first.
"""

import gc
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import pytest  # noqa: E402

_cache = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), ".jax_cache")
jax.config.update("jax_compilation_cache_dir", _cache)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def free_compiled_code():
    """Drops every compiled executable jax holds (its jit and lowering caches).

    XLA:CPU keeps each executable's machine code in memory mappings of its own until the
    executable is freed, a few thousand for an MJX controller or a PPO loop, and Linux caps
    a process at vm.max_map_count (65,530 by default). A session that keeps everything it
    compiled passes the cap near its end; mmap then fails inside XLA and the process dies
    with SIGSEGV (seen in jax's persistent-cache write, at ~63,000 mappings). What a later
    module compiles again comes from the persistent cache."""
    jax.clear_caches()
    gc.collect()


@pytest.fixture(autouse=True, scope="module")
def _free_compiled_code_after_module():
    yield
    free_compiled_code()


# Longest first (measured on a cold cache, 2 cores): with `-n 2 --dist loadfile` a module
# runs whole on one worker, and starting the long ones first keeps them off the end.
SLOW_MODULES = ("test_training.py", "test_multidevice.py", "test_env.py", "test_training_budget.py",
                "test_oracle.py", "test_walk.py", "test_gravity.py", "test_evaluate.py")


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(SLOW_MODULES)}
    items.sort(key=lambda item: rank.get(os.path.basename(str(item.fspath)), len(SLOW_MODULES)))
