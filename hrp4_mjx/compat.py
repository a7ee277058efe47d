"""Version shims, in one place.

brax 0.14.2 calls `jax.device_put_replicated`, which jax 0.10 removed from the public
namespace; the implementation is still in `jax._src.api` (jax 0.10.2 and 0.11.2).
"""

import jax


def install_brax_shims() -> None:
    if not hasattr(jax, "device_put_replicated"):
        from jax._src import api

        jax.device_put_replicated = api.device_put_replicated
