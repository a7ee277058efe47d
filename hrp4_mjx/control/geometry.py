"""Planar (yaw-only) geometry of footstep poses [x, y, yaw], for jax and NumPy alike.

One home for the yaw rotation that the observation, the reward, the feet-collision test
and the renderer all need. `xp` selects the array module (jax.numpy by default; NumPy
for code that runs outside a trace, e.g. the renderer). The expressions are the ones
the environment has always used (rotation matrix, then `R.T @ v`), so moving them here
changes no result bit.
"""

from __future__ import annotations

import jax.numpy as jnp


def yaw_rotation(yaw, dim: int = 2, xp=jnp):
    """Rotation by `yaw` (rad) about z: (2, 2) for dim 2, (3, 3) for dim 3 (frame -> world)."""
    c, s = xp.cos(yaw), xp.sin(yaw)
    if dim == 2:
        return xp.array([[c, -s], [s, c]])
    if dim == 3:
        return xp.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    raise ValueError(f"dim must be 2 or 3, got {dim!r}")


def rotate_xy(yaw, v):
    """(2,) vector v rotated by yaw (rad), frame -> world, written out (no matrix): the
    footstep displacement's form, kept so its results stay bit for bit."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.stack([c * v[0] - s * v[1], s * v[0] + c * v[1]])


def wrap_angle(angle, xp=jnp):
    """Angle wrapped to (-pi, pi]."""
    return xp.arctan2(xp.sin(angle), xp.cos(angle))


def in_frame(pose, vec3):
    """World vector (3,) in the frame of a footstep pose [x, y, yaw] (rotation only; z kept)."""
    xy = yaw_rotation(pose[2]).T @ vec3[:2]
    return jnp.concatenate([xy, vec3[2:]])


def to_world(pose_yaw, vec3):
    """Vector (3,) of a frame of yaw `pose_yaw` in the world (rotation only; z kept)."""
    return jnp.concatenate([yaw_rotation(pose_yaw) @ vec3[:2], vec3[2:]])


def rel_pose(ref, pose):
    """pose [x, y, yaw] relative to ref [x, y, yaw], in ref's frame (yaw wrapped)."""
    xy = yaw_rotation(ref[2]).T @ (pose[:2] - ref[:2])
    return jnp.concatenate([xy, wrap_angle(pose[2] - ref[2])[None]])


__all__ = ["yaw_rotation", "rotate_xy", "wrap_angle", "in_frame", "to_world", "rel_pose"]
