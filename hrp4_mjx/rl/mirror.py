"""The walk's mirror image about the sagittal plane, on observations and actions.

Reflecting the world in its x-z plane (y -> -y) maps a walk onto another walk of the
same robot: the left foot becomes the right one, sideways offsets and yaws
change sign, and angular velocities and momenta, being pseudo-vectors, change the sign
of their x and z components and keep y. HRP-4's model and the controller are symmetric
under it, so a policy that acts well in a state should act, mirrored, in the mirrored
state. A policy trained without that constraint need not: the step-timing agents learned
to lengthen their left-support steps and shorten the right-support ones on flat ground
(docs/gpu_training.md), and lose pushes to their right.

`observation_mirror(layout)` and `action_mirror(cfg)` give the map as index and sign
vectors, ``mirrored = x[..., index] * sign``; the policy network
(`policy.make_policy_network(mirror=...)`) uses them to make pi(M_o o) = M_a pi(o) hold
exactly. Under that reflection the support foot's frame is reflected with the world
(its yaw changes sign), so the entries in that frame map as the world's do, and the map is
one per block (OBS_BLOCK_MIRROR); the angular momenta, which are in the world frame, map
as pseudo-vectors there.
"""

from __future__ import annotations

import numpy as np

from hrp4_mjx.rl.env_config import EnvConfig
from hrp4_mjx.rl.observation import ObsLayout, observation_layout

# block -> (order of its entries in the mirror image, sign of each)
_POINT = ((0, 1, 2), (1.0, -1.0, 1.0))  # a position or velocity (x, y, z): y flips
_PSEUDO = ((0, 1, 2), (-1.0, 1.0, -1.0))  # an angular velocity or momentum: x and z flip
_PLANAR_POSE = ((0, 1, 2), (1.0, -1.0, -1.0))  # (x, y, yaw) or (vx, vy, omega): y and yaw flip
OBS_BLOCK_MIRROR = {
    "support": ((1, 0), (1.0, 1.0)),  # [left, right] one-hot: the feet swap
    "swing_remaining": ((0,), (1.0,)),
    "com_pos": _POINT,
    "com_vel": _POINT,
    "zmp": _POINT,
    "vref": _PLANAR_POSE,
    "zmp_ref": _POINT,
    "base_angvel": _PSEUDO,
    "next_footstep": _PLANAR_POSE,
    "next_footstep_nominal": _PLANAR_POSE,
    "ang_mom": _PSEUDO,
    "ang_mom_des": _PSEUDO,
    "step_timing": ((0, 1), (1.0, 1.0)),  # the current and next swing's change: the same steps
    "floor_tilt": ((0, 1), (1.0, -1.0)),  # gravity's (x, y), a polar vector: y flips
}
# action entry -> sign in the mirror image (no entry swaps with another)
ACTION_MIRROR_SIGN = {"dx": 1.0, "dy": -1.0, "dtheta": -1.0, "xi": 1.0, "timing": 1.0, "gate": 1.0}


def observation_mirror(layout: ObsLayout) -> tuple[np.ndarray, np.ndarray]:
    """(index (size,) int, sign (size,) float32) with mirror(obs) = obs[..., index] * sign,
    frame by frame of a stacked observation."""
    missing = [name for name in layout.names if name not in OBS_BLOCK_MIRROR]
    if missing:
        raise ValueError(f"no mirror map for observation blocks {missing}")
    index, sign = [], []
    for frame in range(layout.frame_stack):
        for name in layout.names:
            start = layout.slice(name, frame).start
            order, signs = OBS_BLOCK_MIRROR[name]
            index += [start + i for i in order]
            sign += list(signs)
    return np.asarray(index, np.int32), np.asarray(sign, np.float32)


def action_mirror(cfg: EnvConfig) -> np.ndarray:
    """(action_size,) float32 sign of every action entry in the mirror image."""
    from hrp4_mjx.rl.env import action_layout

    layout = action_layout(cfg)
    return np.asarray([ACTION_MIRROR_SIGN[name] for name in sorted(layout, key=layout.get)], np.float32)


def distribution_mirror(cfg: EnvConfig) -> np.ndarray:
    """(param_size,) float32 sign of every entry of the policy's distribution parameters in
    the mirror image: [loc (n): the action's signs, scale_raw (n): +1] and, with the hybrid
    gate, [gate_logit: +1] (n = the continuous entries, the gate excluded). tanh is odd, so
    the pre-tanh loc mirrors as the action does."""
    signs = action_mirror(cfg)
    cont = signs[:-1] if cfg.action.gate else signs
    tail = [1.0] if cfg.action.gate else []
    return np.concatenate([cont, np.ones_like(cont), np.asarray(tail, np.float32)]).astype(np.float32)


def policy_mirror(cfg: EnvConfig) -> tuple:
    """The `mirror` argument of policy.make_policy_network for an env of this config:
    (obs index, obs sign, distribution-parameter sign) as tuples (hashable, JSON-able)."""
    index, sign = observation_mirror(observation_layout(cfg))
    return (tuple(int(i) for i in index), tuple(float(s) for s in sign),
            tuple(float(s) for s in distribution_mirror(cfg)))


__all__ = ["OBS_BLOCK_MIRROR", "ACTION_MIRROR_SIGN", "observation_mirror", "action_mirror",
           "distribution_mirror", "policy_mirror"]
