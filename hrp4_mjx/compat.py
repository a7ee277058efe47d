"""Version shims, in one place.

* brax 0.14.2 calls `jax.device_put_replicated`, which jax 0.10 removed from the public
  namespace; the implementation is still in `jax._src.api` (jax 0.10.2 and 0.11.2).
* XLA:CPU keeps each compiled executable's machine code in memory mappings of its own
  (~4,000 for one scenario's environment, measured) until the executable is freed, and
  jax's caches keep every executable a process compiled. Linux caps a process at
  vm.max_map_count mappings (65,530 by default): past it, mmap fails inside XLA and the
  process dies with SIGSEGV. `free_compiled_code` drops them; a process that compiles
  many different programs (a report over many scenarios, the test suite) calls it
  between them.
* mujoco-mjx 3.17.0's `mujoco/mjx/warp/__init__.py` prints two lines on stdout when the
  optional NVIDIA `warp` package is absent (it is, here: MJX runs on JAX):

      Failed to import warp: No module named 'warp'
      Failed to import mujoco_warp: No module named 'warp'

  Importing this module (cheap: no jax, no mujoco) installs an import hook that drops
  exactly those two lines while `mujoco.mjx.warp` is first imported; anything else that
  import prints (warp installed but broken, another message) still reaches stdout, and
  nothing is raised or swallowed. The package's `__init__` imports it, so every
  `hrp4_mjx` import (library, command line, tests) is quiet.
"""

from __future__ import annotations

import contextlib
import importlib.abc
import importlib.machinery
import io
import sys

_WARP_MODULE = "mujoco.mjx.warp"
# the exact lines mujoco/mjx/warp/__init__.py prints when `import warp` fails because the
# package is not installed; other failures ("Failed to import warp: <RuntimeError ...>")
# are kept
WARP_MISSING_LINES = frozenset({
    "Failed to import warp: No module named 'warp'",
    "Failed to import mujoco_warp: No module named 'warp'",
})


def free_compiled_code() -> None:
    """Drops every executable jax holds (its jit and lowering caches), and with them their
    memory mappings; what runs next compiles again (or loads from a persistent cache)."""
    import gc

    import jax

    jax.clear_caches()
    gc.collect()


def install_brax_shims() -> None:
    import jax

    if not hasattr(jax, "device_put_replicated"):
        from jax._src import api

        jax.device_put_replicated = api.device_put_replicated


def drop_warp_missing_lines(text: str) -> str:
    """text without the lines of WARP_MISSING_LINES (every other line kept, in order)."""
    return "".join(line for line in text.splitlines(keepends=True)
                   if line.rstrip("\r\n") not in WARP_MISSING_LINES)


class _QuietLoader(importlib.abc.Loader):
    """Runs the wrapped loader with stdout captured, then writes back what was printed
    minus the warp-missing lines. The module gets its real loader back afterwards."""

    def __init__(self, loader):
        self._loader = loader

    def create_module(self, spec):
        return self._loader.create_module(spec)

    def exec_module(self, module):
        buf = io.StringIO()
        try:
            with contextlib.redirect_stdout(buf):
                self._loader.exec_module(module)
        finally:
            kept = drop_warp_missing_lines(buf.getvalue())
            if kept and sys.stdout is not None:
                sys.stdout.write(kept)
            module.__loader__ = self._loader
            if getattr(module, "__spec__", None) is not None:
                module.__spec__.loader = self._loader

    def __getattr__(self, name):  # resource readers etc.: the real loader's
        return getattr(self._loader, name)


class _QuietWarpFinder(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname, path=None, target=None):
        if fullname != _WARP_MODULE:
            return None
        spec = importlib.machinery.PathFinder.find_spec(fullname, path)
        if spec is not None and spec.loader is not None and hasattr(spec.loader, "exec_module"):
            spec.loader = _QuietLoader(spec.loader)
        return spec


def silence_missing_warp_notice() -> None:
    """Installs the import hook (idempotent; a no-op once mujoco.mjx.warp is imported)."""
    if _WARP_MODULE in sys.modules:
        return
    if not any(isinstance(f, _QuietWarpFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, _QuietWarpFinder())


silence_missing_warp_notice()
