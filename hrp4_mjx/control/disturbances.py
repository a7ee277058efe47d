"""External disturbances as `xfrc_applied` (per robot, no model batching needed).

* Slope: tilting the floor by (tx about x, ty about y) is, for the robot, gravity tilted
  to g' = [-g sin ty, g cos ty sin tx, -g cos tx cos ty] (the seed code's convention).
  The model's own gravity stays [0, 0, -g]; the difference m_i (g' - g) is applied to
  every body i at its CoM (xfrc_applied acts at the body CoM).
* Push: a force on one body for a duration (at its CoM).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco

from hrp4_mjx.control.robot import Robot


def tilted_gravity(g: float, tilt_x: jax.Array, tilt_y: jax.Array) -> jax.Array:
    """g' (3,) for a floor tilted by tilt_x about x and tilt_y about y (rad)."""
    return jnp.stack([-g * jnp.sin(tilt_y), g * jnp.cos(tilt_y) * jnp.sin(tilt_x),
                      -g * jnp.cos(tilt_x) * jnp.cos(tilt_y)])


def slope_wrench(robot: Robot, g: float, tilt_x: jax.Array, tilt_y: jax.Array) -> jax.Array:
    """(nbody, 6) xfrc_applied rows m_i (g' - g) for a tilted floor."""
    mass = jnp.asarray(robot.mj_model.body_mass, jnp.float32)
    tilt_x, tilt_y = jnp.asarray(tilt_x, jnp.float32), jnp.asarray(tilt_y, jnp.float32)
    # z: g (1 - cos tx cos ty), written without the float32 cancellation of 1 - cos
    one_minus = 2 * jnp.sin(tilt_x / 2) ** 2 + jnp.cos(tilt_x) * 2 * jnp.sin(tilt_y / 2) ** 2
    delta = jnp.stack([-g * jnp.sin(tilt_y), g * jnp.cos(tilt_y) * jnp.sin(tilt_x), g * one_minus])
    force = mass[:, None] * delta[None, :]
    return jnp.concatenate([force, jnp.zeros_like(force)], axis=1)


def push_wrench(robot: Robot, body: int | jax.Array, force: jax.Array, active: jax.Array) -> jax.Array:
    """(nbody, 6) xfrc_applied with `force` (3,) N on `body` while `active`."""
    rows = jnp.arange(robot.mj_model.nbody)[:, None] == body
    f = jnp.where(rows & active, force[None, :], 0.0)
    return jnp.concatenate([f, jnp.zeros_like(f)], axis=1)


def body_id(robot: Robot, name: str) -> int:
    """A body by name; "torso" and "base" name the robot's torso and base bodies."""
    name = {"torso": robot.spec.torso_body, "base": robot.spec.base_body}.get(name, name)
    idx = mujoco.mj_name2id(robot.mj_model, mujoco.mjtObj.mjOBJ_BODY, name)
    if idx < 0:
        names = [robot.mj_model.body(i).name for i in range(1, robot.mj_model.nbody)]
        raise ValueError(f"unknown body {name!r} for a push; choose one of {names}")
    return int(idx)


__all__ = ["tilted_gravity", "slope_wrench", "push_wrench", "body_id"]
