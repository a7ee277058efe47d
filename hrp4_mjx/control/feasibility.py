"""Is one tick's IS-MPC QP feasible? The least ZMP-box violation any plan can reach.

For the QP of `ismpc.qp_data(solver, x0, centres)`, each horizontal axis separately:

    min d   s.t.   lo_k - d <= (dt L u)_k <= hi_k + d   (k < N, the moving ZMP box)
                   a'u = b                              (the stability constraint, exact)
                   d >= 0

an LP solved exactly in float64 (scipy's HiGHS). d = 0: some ZMP plan inside the moving
boxes meets the stability constraint, so the QP has a solution and an unconverged ADMM
only needs more iterations. d > 0: none does, by at least d metres: the QP is infeasible
(the CoM state has left what the footstep plan can capture), whatever the solver does.
An oracle for diagnostics and tests, not for the jitted controller.
"""

from __future__ import annotations

import numpy as np

from hrp4_mjx.control import ismpc
from hrp4_mjx.control.config import ControllerConfig


def least_box_violation(cfg: ControllerConfig, solver: ismpc.IsmpcSolver, x0, centres) -> np.ndarray:
    """(2,) float64: the LP's d, m, for the x and y axes of one tick's QP (x0 (3, 3) the
    Kalman estimate, centres (3, N) the moving-constraint centres)."""
    from scipy.optimize import linprog

    mats = ismpc.condensed_matrices(cfg)
    n = cfg.horizon
    _, lo, hi = (np.asarray(v, np.float64) for v in ismpc.qp_data(solver, x0, centres))
    box = np.asarray(mats["box"], np.float64)
    a_ub = np.vstack([np.hstack([box, -np.ones((n, 1))]), np.hstack([-box, -np.ones((n, 1))])])
    a_eq = np.r_[np.asarray(mats["stab_row"], np.float64), 0.0][None]
    out = np.zeros(2)
    for ax in range(2):
        res = linprog(np.r_[np.zeros(n), 1.0], A_ub=a_ub, b_ub=np.r_[hi[ax, :n], -lo[ax, :n]],
                      A_eq=a_eq, b_eq=[lo[ax, n]], bounds=[(None, None)] * n + [(0, None)],
                      method="highs")
        if res.status != 0:
            raise RuntimeError(f"least-violation LP failed on axis {ax}: {res.message}")
        out[ax] = res.x[-1]
    return out
