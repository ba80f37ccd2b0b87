"""Top views of evaluated episodes, drawn like the paper's Fig. 4.

Each panel shows one episode from above, to scale: the obstacles (cylinders as circles, walls as
rotated rectangles, shaded by height so that steppable low ones and tall ones differ), the body's
path (blue line), the foot contacts as dots coloured by leg, the targets (squares, filled once
reached) and the clash, if the episode ended in one. :class:`EpisodeRecord` holds what a panel
needs; ``hexsandbox.evaluation.evaluate`` fills it with ``record=True``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hexsandbox.core.robot import LEG_NAMES

LOW_HEIGHT = 0.10  # obstacles up to this height are steppable (SPEC §3, hexsandbox.core.maps) [m]
LEG_COLORS = ("tab:red", "tab:orange", "tab:olive", "tab:purple", "tab:cyan", "tab:pink")  # LEG_NAMES order
LOW_COLOR, TALL_COLOR = "#c9c9c9", "#555555"  # face colours of low and tall obstacles
MAX_PANELS = 6  # more episodes than this would make unreadable panels; the first six are drawn


@dataclass(frozen=True)
class EpisodeRecord:
    """One episode's trajectory in the world frame (GCS), for drawing and inspection."""

    name: str  # map name, shown as the panel title
    obstacle_kind: np.ndarray  # (M,) 0 cylinder, 1 wall (empty slots removed)
    obstacle_center: np.ndarray  # (M, 2) footprint centre xy [m]
    obstacle_yaw: np.ndarray  # (M,) wall direction [rad]
    obstacle_half: np.ndarray  # (M, 2) (radius, radius) or (length/2, thickness/2) [m]
    obstacle_height: np.ndarray  # (M,) [m]
    body_path: np.ndarray  # (T + 1, 3) body x, y, yaw after reset and after each HLC step [m, rad]
    contact_leg: np.ndarray  # (K,) leg index (LEG_NAMES order) of each foot contact
    contact_xy: np.ndarray  # (K, 2) world xy where that foot touched down [m]
    targets: np.ndarray  # (J, 2) world xy of every target pursued, in order [m]
    reached: np.ndarray  # (J,) bool, whether that target was reached
    event: str | None  # how the episode ended: "collision" / "fall" / "unsafe", or None (step limit)
    clash_xy: np.ndarray | None  # (2,) body xy at the clash [m], None without one
    steps: int  # HLC steps taken
    reward_paper: float  # episode return under eq. 1
    reward_deeploco: float  # episode return under eq. 2


def _obstacle_patches(ax, rec: EpisodeRecord) -> None:
    from matplotlib.patches import Circle, Polygon

    for k in range(len(rec.obstacle_kind)):
        color = LOW_COLOR if rec.obstacle_height[k] <= LOW_HEIGHT else TALL_COLOR
        center = rec.obstacle_center[k]
        if rec.obstacle_kind[k] == 0:
            patch = Circle(tuple(center), rec.obstacle_half[k, 0], facecolor=color, edgecolor="black", lw=0.5)
        else:
            c, s = math.cos(rec.obstacle_yaw[k]), math.sin(rec.obstacle_yaw[k])
            hl, ht = rec.obstacle_half[k]
            corners = np.array([[-hl, -ht], [hl, -ht], [hl, ht], [-hl, ht]]) @ np.array([[c, s], [-s, c]])
            patch = Polygon(corners + center, closed=True, facecolor=color, edgecolor="black", lw=0.5)
        ax.add_patch(patch)


def _panel(ax, rec: EpisodeRecord) -> None:
    _obstacle_patches(ax, rec)
    for leg in range(len(LEG_NAMES)):
        xy = rec.contact_xy[rec.contact_leg == leg]
        ax.scatter(xy[:, 0], xy[:, 1], s=6, color=LEG_COLORS[leg], zorder=3)
    ax.plot(rec.body_path[:, 0], rec.body_path[:, 1], color="tab:blue", lw=1.5, zorder=4)
    ax.plot(*rec.body_path[0, :2], marker="o", color="tab:blue", ms=5, zorder=5)
    for (tx, ty), hit in zip(rec.targets, rec.reached, strict=True):
        ax.plot(
            tx,
            ty,
            marker="s",
            ms=8,
            zorder=5,
            color="tab:green",
            markerfacecolor="tab:green" if hit else "none",
            markeredgewidth=1.5,
        )
    if rec.clash_xy is not None:
        ax.plot(*rec.clash_xy, marker="X", ms=12, color="red", markeredgecolor="black", zorder=6)
        ax.annotate(rec.event, rec.clash_xy, xytext=(6, 6), textcoords="offset points", color="red")
    pts = np.concatenate([rec.body_path[:, :2], rec.targets.reshape(-1, 2)])
    lo, hi = pts.min(0) - 1.5, pts.max(0) + 1.5
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_title(
        f"{rec.name}: {sum(rec.reached)} target(s), {rec.event or 'no clash'}, {rec.steps} steps", fontsize=9
    )
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def _legend_handles() -> list:
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles = [
        Patch(facecolor=LOW_COLOR, edgecolor="black", label=f"low obstacle (<= {LOW_HEIGHT:.2f} m)"),
        Patch(facecolor=TALL_COLOR, edgecolor="black", label="tall obstacle"),
        Line2D([], [], color="tab:blue", label="body path"),
        Line2D([], [], ls="", marker="s", color="tab:green", label="target (filled: reached)"),
        Line2D([], [], ls="", marker="X", color="red", markeredgecolor="black", label="clash"),
    ]
    handles += [
        Line2D([], [], ls="", marker="o", color=c, label=n)
        for n, c in zip(LEG_NAMES, LEG_COLORS, strict=True)
    ]
    return handles


def plot_topview(records: Sequence[EpisodeRecord], path: str | Path) -> Path:
    """Draw up to :data:`MAX_PANELS` episodes, one panel each, into the PNG ``path``; returns it."""
    if not records:
        raise ValueError("plot_topview: no episodes to draw")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    records = list(records)[:MAX_PANELS]
    ncols = min(3, len(records))
    nrows = math.ceil(len(records) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.5 * ncols + 2.2, 4.2 * nrows), squeeze=False)
    for ax, rec in zip(axes.ravel(), records, strict=False):
        _panel(ax, rec)
    for ax in axes.ravel()[len(records) :]:
        ax.axis("off")
    fig.legend(handles=_legend_handles(), loc="center right", fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0, 1 - 2.0 / fig.get_figwidth(), 1))
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
