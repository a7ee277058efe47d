"""Why an episode ends: the one table of termination reasons, and the tests behind them.

`TERMINATIONS` lists every reason once, with the RewardConfig field of its penalty
multiplier (r_state, eq. 7: terminated_penalty x multiplier). The reward (`rewards.py`),
the env's metrics (`termination/<name>`) and the evaluation's `falls_by_reason` all read
this table, so a reason added here appears everywhere, in the same order.

Detection (`detect`, on the K ticks of one agent step), as in the report's code: the
IS-MPC did not converge (with a primal residual above tolerance: the ZMP must leave its
box, "inaccurate"; a dual residual only: "max iters"), the whole-body ID was infeasible,
the sole boxes overlap, the robot fell (`fallen`, the same test the nominal walk uses),
or the state went non-finite. `terminal_reasons` then decides which of those END the
episode (a non-finite state hides the others; IS-MPC failures only with
`terminate_on_mpc_failure`), and `terminated` is their disjunction: the one place
"terminated" is computed.
"""

from __future__ import annotations

import dataclasses
import functools

import jax.numpy as jnp
import numpy as np

from hrp4_mjx.control import geometry
from hrp4_mjx.rl.env_config import EnvConfig

FALL_COM_DROP_M = 0.15
FALL_TILT_RAD = 0.5


@dataclasses.dataclass(frozen=True)
class Termination:
    """One reason an episode ends: `name` (metrics key termination/<name>) and the
    RewardConfig field (EnvConfig.reward) of its multiplier of terminated_penalty."""

    name: str
    penalty_field: str
    doc: str


TERMINATIONS = (
    Termination("mpc_inaccurate", "penalty_mpc_inaccurate",
                "IS-MPC not converged with a primal residual above tolerance (ZMP outside its box)"),
    Termination("mpc_max_iters", "penalty_mpc_max_iters",
                "IS-MPC not converged in its iteration budget (dual residual only)"),
    Termination("id_infeasible", "penalty_id_infeasible", "whole-body inverse dynamics infeasible"),
    Termination("feet_collision", "penalty_feet_collision", "the sole boxes overlap"),
    # a fall and a non-finite state are not in eq. 7: both are charged penalty_fall
    Termination("fall", "penalty_fall",
                f"CoM below h - {FALL_COM_DROP_M} m or torso tilt above {FALL_TILT_RAD} rad"),
    Termination("nonfinite", "penalty_fall", "the physics state became non-finite"),
)
REASONS = tuple(t.name for t in TERMINATIONS)
MPC_REASONS = ("mpc_inaccurate", "mpc_max_iters")


def fallen(com_height, torso_tilt, lip_height):
    """Per tick (bool, the inputs' shape): the CoM dropped more than FALL_COM_DROP_M below
    the LIP height h, or the torso tilted more than FALL_TILT_RAD from vertical (a
    humanoid that far gone does not recover). NumPy or jax arrays."""
    return (com_height < lip_height - FALL_COM_DROP_M) | (torso_tilt > FALL_TILT_RAD)


def nonfinite_ticks(finite, com_pos):
    """Per tick (bool, finite's shape): the physics state was not finite after the tick,
    or the CoM (..., 3) is not. NumPy or jax arrays."""
    xp = np if isinstance(com_pos, np.ndarray) else jnp
    return ~finite | ~xp.all(xp.isfinite(com_pos), axis=-1)


def feet_collide(sole_pos, sole_yaw, sole_size):
    """() bool: the sole boxes overlap (right sole's centre inside the left sole's
    rectangle grown by the other sole, in the left sole's frame; exact for parallel feet).
    sole_pos (2, 3), sole_yaw (2,) [left, right]; sole_size (length, width) m."""
    sole_length, sole_width = sole_size
    rel = geometry.yaw_rotation(sole_yaw[0]).T @ (sole_pos[1, :2] - sole_pos[0, :2])
    return (jnp.abs(rel[0]) < sole_length) & (jnp.abs(rel[1]) < sole_width)


def detect(ticks, primal_tol: float, lip_height: float, sole_size) -> dict:
    """Every failure of one agent step, {name: () bool} in TERMINATIONS order, from its
    stacked controller.TickInfo (K ticks); feet collision on the last tick."""
    primal_bad = jnp.any(ticks.mpc_primal_residual > primal_tol)
    mpc_bad = ~jnp.all(ticks.mpc_converged)
    found = {
        "mpc_inaccurate": mpc_bad & primal_bad,
        "mpc_max_iters": mpc_bad & ~primal_bad,
        "id_infeasible": ~jnp.all(ticks.id_ok),
        "feet_collision": feet_collide(ticks.sole_pos[-1], ticks.sole_yaw[-1], sole_size),
        "fall": jnp.any(fallen(ticks.com_pos[:, 2], ticks.torso_tilt, lip_height)),
        "nonfinite": jnp.any(nonfinite_ticks(ticks.finite, ticks.com_pos)),
    }
    assert tuple(found) == REASONS
    return found


def terminal_reasons(cfg: EnvConfig, reasons: dict) -> dict:
    """The reasons that end the episode this step, from every failure detected ({name: ()
    bool}, keys = REASONS). A non-finite state hides the others (they are read from it);
    with cfg.reward.terminate_on_mpc_failure off the IS-MPC failures do not end it (the walk
    goes on with the ADMM's best iterate until the physics ends it)."""
    nonfinite = reasons["nonfinite"]
    out = {k: v & ~nonfinite if k != "nonfinite" else v for k, v in reasons.items()}
    if not cfg.reward.terminate_on_mpc_failure:
        for k in MPC_REASONS:
            out[k] = jnp.zeros_like(out[k])
    return out


def terminated(reasons: dict):
    """() bool (or the inputs' shape): any reason holds. The one definition of
    "terminated" (env, reward, curriculum and evaluation all use it)."""
    return functools.reduce(jnp.logical_or, (reasons[name] for name in REASONS))


def penalties(cfg: EnvConfig):
    """(len(TERMINATIONS),) float32 r_state of each reason: terminated_penalty x its multiplier."""
    rc = cfg.reward
    return rc.terminated_penalty * jnp.array([getattr(rc, t.penalty_field) for t in TERMINATIONS],
                                             jnp.float32)


__all__ = ["Termination", "TERMINATIONS", "REASONS", "FALL_COM_DROP_M", "FALL_TILT_RAD", "fallen",
           "nonfinite_ticks", "feet_collide", "detect", "terminal_reasons", "terminated", "penalties"]
