"""hrp4_mjx: batched IS-MPC + whole-body inverse dynamics walking for HRP-4 in MJX."""

from hrp4_mjx import compat  # noqa: F401  (first: silences mujoco.mjx's "Failed to import warp")
from hrp4_mjx.config import ControllerConfig

__all__ = ["ControllerConfig"]
