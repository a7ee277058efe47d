"""Plots of walks (report Fig. 3 style): planned vs actual footsteps, CoM path."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.patches as mpatches  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from hrp4_mjx.control.robots import HRP4  # noqa: E402

# the default sole (length x width, m) is HRP-4's own; callers pass their robot's
DEFAULT_SOLE_SIZE = HRP4.sole_size
LEFT_COLOUR, RIGHT_COLOUR, COM_COLOUR = "tab:red", "tab:blue", "tab:green"


def _sole(ax, x, y, yaw, colour, filled, size=DEFAULT_SOLE_SIZE):
    length, width = size
    rect = mpatches.Rectangle((-length / 2, -width / 2), length, width,
                              facecolor=colour if filled else "none", edgecolor=colour,
                              alpha=0.35 if filled else 1.0, linewidth=1.2)
    transform = matplotlib.transforms.Affine2D().rotate(yaw).translate(x, y) + ax.transData
    rect.set_transform(transform)
    ax.add_patch(rect)


def _finish_floor_plan(fig, ax, handles, title, path):
    """Legend, equal axes in metres, grid; saved and closed."""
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


def plot_footsteps(path, plan, sole_xy_yaw_landed, com_xy, title="", sole_size=DEFAULT_SOLE_SIZE):
    """Planned footsteps filled, actual landings outlined (red left, blue right), CoM dotted.

    plan: Plan (NumPy-convertible); sole_xy_yaw_landed: list of (foot 0/1, x, y, yaw) of
    actual landings; com_xy: (T, 2) CoM path.
    """
    n = int(plan.num_steps)
    pose, left = np.asarray(plan.pose), np.asarray(plan.support_left)
    fig, ax = plt.subplots(figsize=(9, 5))
    for j in range(n):
        _sole(ax, pose[j, 0], pose[j, 1], pose[j, 2], LEFT_COLOUR if left[j] else RIGHT_COLOUR, True,
              sole_size)
    for foot, x, y, yaw in sole_xy_yaw_landed:
        _sole(ax, x, y, yaw, LEFT_COLOUR if foot == 0 else RIGHT_COLOUR, False, sole_size)
    ax.plot(com_xy[:, 0], com_xy[:, 1], ":", color=COM_COLOUR, linewidth=2, label="CoM")
    handles = [mpatches.Patch(color=LEFT_COLOUR, alpha=0.35, label="planned left"),
               mpatches.Patch(color=RIGHT_COLOUR, alpha=0.35, label="planned right"),
               mpatches.Patch(facecolor="none", edgecolor="k", label="actual (outline)"),
               plt.Line2D([], [], linestyle=":", color=COM_COLOUR, label="CoM")]
    _finish_floor_plan(fig, ax, handles, title, path)


# ---- scenario evaluation plots (report section 4-5) ----------------------------------

def plot_scenario_footsteps(path, res: dict, episode: int = 0, title: str = "",
                            sole_size=DEFAULT_SOLE_SIZE):
    """Nominal footsteps dashed and filled, executed (displaced) footsteps outlined, CoM
    dotted, pushes as arrows at their application point scaled 1/100 (1 m per 100 N)."""
    tr = res["trace"]
    live = tr["live"][episode].astype(bool)
    n = int(res["num_steps"][episode])
    nominal, actual = res["nominal_pose"][episode], res["plan_pose"][episode]
    left = res["plan_support_left"][episode]
    fig, ax = plt.subplots(figsize=(9, 5))
    for j in range(n):
        colour = LEFT_COLOUR if left[j] else RIGHT_COLOUR
        _sole(ax, *nominal[j], colour, True, sole_size)
        ax.patches[-1].set_linestyle("--")
        _sole(ax, *actual[j], colour, False, sole_size)
    com = tr["com_pos"][episode][live].reshape(-1, 3)
    ax.plot(com[:, 0], com[:, 1], ":", color=COM_COLOUR, linewidth=2)
    active = tr["push_active"][episode][live].any(-1)
    onsets = np.nonzero(active & ~np.concatenate([[False], active[:-1]]))[0]
    for k in onsets:
        p, f = tr["push_point"][episode][live][k], tr["push_force"][episode][live][k]
        ax.annotate("", xy=(p[0], p[1]), xytext=(p[0] - f[0] / 100, p[1] - f[1] / 100),
                    arrowprops=dict(arrowstyle="-|>", color="k", linewidth=1.5))
    handles = [mpatches.Patch(color=LEFT_COLOUR, alpha=0.35, label="nominal left (filled)"),
               mpatches.Patch(color=RIGHT_COLOUR, alpha=0.35, label="nominal right (filled)"),
               mpatches.Patch(facecolor="none", edgecolor="k", label="executed (outline)"),
               plt.Line2D([], [], linestyle=":", color=COM_COLOUR, label="CoM"),
               plt.Line2D([], [], color="k", marker=">", label="push (1 m = 100 N)")]
    _finish_floor_plan(fig, ax, handles, title, path)


def plot_time_series(path, res: dict, episode: int = 0, dt_step: float = 0.1, threshold=None,
                     title: str = ""):
    """Per agent step over time: xi, p(act) (hybrid) and whether the agent acted; per tick:
    the residual r(t) with its threshold and the pushes shaded; e_L (approach 4 only)."""
    tr = res["trace"]
    live = tr["live"][episode].astype(bool)
    steps = int(live.sum())
    t_step = np.arange(steps) * dt_step
    r = tr["residual"][episode][:steps].reshape(-1)
    ticks = r.shape[0]
    t_tick = np.arange(ticks) * dt_step / tr["residual"].shape[-1]
    push = tr["push_active"][episode][:steps].reshape(-1)
    has_l = bool(np.any(tr["ang_mom_error"][episode][:steps] > 0))
    fig, axes = plt.subplots(4 if has_l else 3, 1, figsize=(9, 9 if has_l else 7), sharex=True)
    axes[0].plot(t_step, tr["xi"][episode][:steps], color="tab:purple")
    axes[0].set_ylabel("xi")
    axes[0].set_ylim(-0.05, 1.05)
    axes[1].plot(t_step, tr["p_act"][episode][:steps], color="tab:orange", label="p(act)")
    axes[1].step(t_step, tr["acted"][episode][:steps], where="post", color="k", alpha=0.5,
                 label="acted (displacement applied)")
    axes[1].set_ylabel("p(act) / gate")
    axes[1].set_ylim(-0.05, 1.05)
    axes[1].legend(loc="upper right", fontsize=8)
    axes[2].plot(t_tick, r, color="tab:blue", label="r(t)")
    if threshold is not None:
        axes[2].axhline(threshold, color="tab:red", linestyle="--", label="threshold")
        axes[2].axhline(-threshold, color="tab:red", linestyle="--")
    axes[2].fill_between(t_tick, 0, 1, where=push > 0, transform=axes[2].get_xaxis_transform(),
                         color="k", alpha=0.15, label="push")
    axes[2].set_ylabel("residual r [m^2/s]")
    axes[-1].set_xlabel("t [s]")
    if has_l:  # approach 4 (report Fig. 11b)
        axes[3].plot(t_step, tr["ang_mom_error"][episode][:steps], color="tab:green")
        axes[3].set_ylabel("e_L [kg m^2/s]")
    axes[2].legend(loc="upper right", fontsize=8)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_sweep_polygon(path, sweeps: list, title: str = ""):
    """Report Figs. 22-24: per agent, the limit per direction as a polygon (solid: every
    episode succeeds up to there; dotted: at least one does)."""
    fig, ax = plt.subplots(figsize=(6, 6))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    unit = sweeps[0]["unit"]
    for i, sw in enumerate(sweeps):
        dirs = list(sw["limits"])
        if sw["kind"] == "slope":
            unit_vec = {"+X": (1, 0), "-X": (-1, 0), "+Y": (0, 1), "-Y": (0, -1)}
            order = [d for d in ("+X", "+Y", "-X", "-Y") if d in dirs]
            vecs = [unit_vec[d] for d in order]
        else:
            order = sorted(dirs, key=float)
            vecs = [(np.cos(np.radians(float(d))), np.sin(np.radians(float(d)))) for d in order]
        for which, style in (("all", "-"), ("any", ":")):
            pts = np.array([[v[0] * sw["limits"][d][which], v[1] * sw["limits"][d][which]]
                            for d, v in zip(order, vecs, strict=True)])
            pts = np.vstack([pts, pts[:1]])
            ax.plot(pts[:, 0], pts[:, 1], style, color=colours[i % len(colours)], marker="o",
                    label=f"{sw['agent']} ({'all' if which == 'all' else 'any'} succeed)")
    ax.axhline(0, color="k", linewidth=0.5)
    ax.axvline(0, color="k", linewidth=0.5)
    ax.set_aspect("equal")
    label = "slope rising along" if sweeps[0]["kind"] == "slope" else "push towards"
    ax.set_xlabel(f"{label} x [{unit}]")
    ax.set_ylabel(f"{label} y [{unit}]")
    ax.legend(fontsize=7, loc="best")
    ax.grid(True, alpha=0.3)
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
