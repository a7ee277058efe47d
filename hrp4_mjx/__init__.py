"""hrp4_mjx: batched IS-MPC + whole-body inverse dynamics walking for HRP-4 in MJX."""

from hrp4_mjx import compat  # noqa: F401  (first: it silences mujoco.mjx's missing-warp notice)
from hrp4_mjx.control.config import ControllerConfig

__all__ = ["ControllerConfig"]
