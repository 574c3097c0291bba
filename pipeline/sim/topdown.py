"""Top-down maps: floor plan, furniture, objects, reachable grid and an optional path."""

from __future__ import annotations

import numpy as np


def draw_topdown(
    scene,
    path_states: list[int] | None = None,
    target: str | None = None,
    ax=None,
    title: str | None = None,
):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    own = ax is None
    if own:
        fig, ax = plt.subplots(figsize=(7, 7), dpi=110)
    g, (ox, oz) = scene.cells, scene.origin
    nx, nz = g.shape
    ax.imshow(
        np.where(g.T, 0.93, 0.35),
        origin="lower",
        cmap="gray",
        vmin=0,
        vmax=1,
        extent=(ox, ox + nx * 0.25, oz, oz + nz * 0.25),
    )
    for inst in scene.instances:
        if inst.category == "structure" and inst.cls not in ("Door",):
            continue
        x0, _, z0 = inst.aabb_min
        x1, _, z1 = inst.aabb_max
        is_target = inst.cls in scene.targets
        face = {
            "furniture": "#b59b7c",
            "target": "#d9534f",
            "distractor": "#7aa6c2",
            "structure": "#6b4f2a",
        }[inst.category]
        if inst.category == "target" and not is_target:
            face = "#e6a15c"
        if target and inst.cls == target:
            face = "#2ca02c"
        ax.add_patch(
            Rectangle(
                (x0, z0),
                x1 - x0,
                z1 - z0,
                facecolor=face,
                edgecolor="k",
                lw=0.5,
                alpha=0.85,
                zorder=2,
            )
        )
        if inst.category in ("target",) or (target and inst.cls == target):
            ax.text(
                (x0 + x1) / 2,
                (z0 + z1) / 2,
                inst.cls,
                fontsize=6,
                ha="center",
                va="center",
                zorder=5,
            )
    pos = scene.graph.positions
    ax.scatter(pos[:, 0], pos[:, 1], s=4, c="#1f77b4", zorder=3, label="reachable")
    if target:
        vis = scene.target_visible(target).reshape(-1, 16).any(1)
        ax.scatter(
            pos[vis, 0],
            pos[vis, 1],
            s=14,
            facecolors="none",
            edgecolors="#2ca02c",
            zorder=4,
            label=f"{target} visible",
        )
    if path_states:
        pts = np.array([[scene.graph.pose(s)[0], scene.graph.pose(s)[1]] for s in path_states])
        ax.plot(pts[:, 0], pts[:, 1], "-", color="#ff7f0e", lw=2, zorder=6, label="path")
        ax.scatter(pts[:1, 0], pts[:1, 1], s=50, c="#ff7f0e", marker="o", zorder=7)
        x, z, rot, _ = scene.graph.pose(path_states[-1])
        ax.arrow(
            x,
            z,
            0.2 * np.sin(np.deg2rad(rot)),
            0.2 * np.cos(np.deg2rad(rot)),
            width=0.03,
            color="#ff7f0e",
            zorder=7,
        )
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.set_title(title or f"{scene.id} ({scene.room_type}, {scene.info.split})")
    ax.legend(loc="upper right", fontsize=7)
    if own:
        fig.tight_layout()
        return fig
    return ax
