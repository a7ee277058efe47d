"""Plots of walks (report Fig. 3 style): planned vs actual footsteps, CoM path."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.patches as mpatches  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

SOLE_LENGTH_M, SOLE_WIDTH_M = 0.25, 0.13
LEFT_COLOUR, RIGHT_COLOUR, COM_COLOUR = "tab:red", "tab:blue", "tab:green"


def _sole(ax, x, y, yaw, colour, filled):
    rect = mpatches.Rectangle((-SOLE_LENGTH_M / 2, -SOLE_WIDTH_M / 2), SOLE_LENGTH_M, SOLE_WIDTH_M,
                              facecolor=colour if filled else "none", edgecolor=colour,
                              alpha=0.35 if filled else 1.0, linewidth=1.2)
    transform = matplotlib.transforms.Affine2D().rotate(yaw).translate(x, y) + ax.transData
    rect.set_transform(transform)
    ax.add_patch(rect)


def plot_footsteps(path, plan, sole_xy_yaw_landed, com_xy, title=""):
    """Planned footsteps filled, actual landings outlined (red left, blue right), CoM dotted.

    plan: Plan (NumPy-convertible); sole_xy_yaw_landed: list of (foot 0/1, x, y, yaw) of
    actual landings; com_xy: (T, 2) CoM path.
    """
    n = int(plan.num_steps)
    pose, left = np.asarray(plan.pose), np.asarray(plan.support_left)
    fig, ax = plt.subplots(figsize=(9, 5))
    for j in range(n):
        _sole(ax, pose[j, 0], pose[j, 1], pose[j, 2], LEFT_COLOUR if left[j] else RIGHT_COLOUR, True)
    for foot, x, y, yaw in sole_xy_yaw_landed:
        _sole(ax, x, y, yaw, LEFT_COLOUR if foot == 0 else RIGHT_COLOUR, False)
    ax.plot(com_xy[:, 0], com_xy[:, 1], ":", color=COM_COLOUR, linewidth=2, label="CoM")
    handles = [mpatches.Patch(color=LEFT_COLOUR, alpha=0.35, label="planned left"),
               mpatches.Patch(color=RIGHT_COLOUR, alpha=0.35, label="planned right"),
               mpatches.Patch(facecolor="none", edgecolor="k", label="actual (outline)"),
               plt.Line2D([], [], linestyle=":", color=COM_COLOUR, label="CoM")]
    ax.legend(handles=handles, loc="best", fontsize=8)
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.margins(0.1)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
