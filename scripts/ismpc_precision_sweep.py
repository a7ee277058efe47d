"""The IS-MPC's accuracy if its products ran in TF32, emulated on any machine: both
operands of every product in ismpc.py and qp.py rounded to TF32's 10 mantissa bits
(round to nearest) and multiplied in float32, as an NVIDIA tensor core does at JAX's
default matmul precision. Errors of the first input u0 (m/s), the predicted ZMP (m) and
the primal residual against the exact float64 QP, on the closed-loop test of
tests/test_ismpc.py, for both ADMM coordinates (p50 / p95 / max).

    python scripts/ismpc_precision_sweep.py fp32 tf32
"""
import dataclasses
import os
import sys

import jax
import jax.numpy as jnp

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tests"))
import test_ismpc as closed_loop_test  # noqa: E402

from hrp4_mjx.control import ismpc  # noqa: E402
from hrp4_mjx.control import qp as qp_lib  # noqa: E402
from hrp4_mjx.control.linalg import HIGHEST  # noqa: E402


def to_tf32(x):
    bits = jax.lax.bitcast_convert_type(x.astype(jnp.float32), jnp.uint32)
    bits = (bits + jnp.uint32(0x1000)) & jnp.uint32(0xFFFFE000)  # 23 -> 10 mantissa bits, nearest
    return jax.lax.bitcast_convert_type(bits, jnp.float32)


def mm_tf32(a, b):
    return jnp.matmul(to_tf32(a), to_tf32(b), precision=HIGHEST)


def main(modes) -> int:
    if not modes or any(m not in ("fp32", "tf32") for m in modes):
        print(__doc__, file=sys.stderr)
        return 2
    t = closed_loop_test
    for mode in modes:
        if mode == "tf32":  # every product of both solvers (the modules look mm up when they run)
            ismpc.mm = mm_tf32
            qp_lib._mm = mm_tf32
        for coords in ("zmp", "input"):
            cfg = dataclasses.replace(t.CFG, mpc_admm_coords=coords)
            err = t.sample_errors(t.closed_loop(ismpc.make_ismpc(cfg)), t.SAMPLES)
            print(f"{mode} {coords}: u0 {t._pct(err['u0'])} | zmp {t._pct(err['zmp'])} | "
                  f"primal {t._pct(err['primal'])}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
