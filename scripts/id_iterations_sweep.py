"""The whole-body ID's accuracy against its iteration counts: float32 torques of
`solve_id` with id_ipm_iters x id_polish_iters against the exact float64 quadprog oracle
of tests/id_oracle.py, on the problem sets of tests/test_wbc.py (320 walk-like states, 160
with 4x task accelerations, the recorded walk ticks of tests/data/id_states.npz).

    python scripts/id_iterations_sweep.py 4,6,8,10,12 1,2     (one JSON line per setting)
"""
import dataclasses
import json
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tests"))
import id_oracle as oracle  # noqa: E402

from hrp4_mjx import ControllerConfig  # noqa: E402
from hrp4_mjx.control.wbc import IdProblem, solve_id  # noqa: E402

FIELDS = ("mass_matrix", "bias", "task_jac", "task_acc", "task_weight", "contact_jac", "contact_active")


def problems_and_oracle(cfg: ControllerConfig):
    """The stacked float32 problems, the oracle's torques and the torque limits."""
    model = oracle.load_model()
    sets = dict(walk=oracle.make_problems(model=model, n=320, seed=0),
                stress=oracle.make_problems(model=model, n=160, seed=1, acc_scale=4.0))
    with np.load(os.path.join(ROOT, "tests", "data", "id_states.npz")) as f:
        sets["recorded"] = {k: np.asarray(f[k], np.float64) for k in FIELDS}
    ref_tau = np.concatenate([oracle.solve_oracle_batch(ps, cfg.mu, cfg.foot_size, cfg.wrench_reg)["tau"]
                              for ps in sets.values()])
    stacked = {k: np.concatenate([ps[k] for ps in sets.values()]) for k in FIELDS}
    problem = IdProblem(**{k: jnp.asarray(stacked[k], jnp.float32) for k in FIELDS})
    return problem, ref_tau, model.actuator_ctrlrange[:, 1]


def accuracy(cfg: ControllerConfig, problem, ref_tau, limit) -> dict:
    sol = jax.device_get(jax.jit(jax.vmap(lambda p: solve_id(p, cfg)))(problem))
    err = np.abs(np.asarray(sol.tau, np.float64) - ref_tau)  # (n, nu) N*m
    per_state = err.max(axis=1)
    return dict(ipm=cfg.id_ipm_iters, polish=cfg.id_polish_iters, n=len(per_state),
                p50=float(np.median(per_state)), p95=float(np.percentile(per_state, 95)),
                max=float(per_state.max()), worst_pct_of_limit=float(100 * (err / limit).max()),
                ok=float(np.mean(sol.ok)), polished=float(np.mean(sol.polished)))


def main(argv) -> int:
    if len(argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    ipm_list, polish_list = ([int(a) for a in arg.split(",")] for arg in argv)
    base = ControllerConfig()
    problem, ref_tau, limit = problems_and_oracle(base)
    for ipm in ipm_list:
        for polish in polish_list:
            cfg = dataclasses.replace(base, id_ipm_iters=ipm, id_polish_iters=polish)
            print(json.dumps(accuracy(cfg, problem, ref_tau, limit)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
