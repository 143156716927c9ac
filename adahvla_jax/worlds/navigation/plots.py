"""Top-down plots: layouts, goals and the paths rollouts took (read from the evidence files)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from envs_mjx.go2 import constants as C  # noqa: E402
from envs_mjx.go2.layouts import landmark_corners  # noqa: E402


def draw_layout(ax, layout: dict, instance: dict | None = None) -> None:
    for x0, y0, x1, y1 in layout["walls"]:
        ax.plot([x0, x1], [y0, y1], color="0.25", lw=2.5, solid_capstyle="butt")
    for lm in layout["landmarks"]:
        box = landmark_corners(lm)
        ax.fill(box[:, 0], box[:, 1], color=C.COLORS[lm["color"]], alpha=0.8, ec="k", lw=0.5)
    for d in layout["doorways"]:
        ax.plot(*d["center"], "s", color=C.COLORS[d["color"]], ms=7, mec="k", mew=0.5)
    for room in layout["rooms"]:
        x0, y0, x1, y1 = room["rect"]
        ax.text((x0 + x1) / 2, y1 - 0.3, room["name"], ha="center", va="top", fontsize=6, color="0.4")
    if instance:
        for k, g in enumerate(instance["goals"]):
            ax.add_patch(plt.Circle(g["point"], g["radius"], fill=False, ls="--", color="k", lw=0.7))
            ax.text(*g["point"], str(k + 1), ha="center", va="center", fontsize=7)
        x, y, yaw = instance["start"]
        ax.arrow(x, y, 0.5 * np.cos(yaw), 0.5 * np.sin(yaw), width=0.06, color="k")
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def plot_trajectories(out: Path, suite: dict, instance_ids: list[str], runs: dict[str, Path] | None = None,
                      name: str = "trajectories.png") -> Path:
    """One panel per instance; each run's repeat-0 path drawn over the layout."""
    from adahvla_jax.evidence import read
    runs = runs or {"": Path(out)}
    layouts = {lay["name"]: lay for lay in suite["layouts"]}
    by_id = {i["id"]: i for i in suite["instances"]}
    n = len(instance_ids)
    cols = min(n, 3)
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.6 * rows), squeeze=False)
    colors = ["tab:red", "tab:blue", "tab:green", "tab:purple"]
    for ax, iid in zip(axes.flat, instance_ids):
        inst = by_id[iid]
        draw_layout(ax, layouts[inst["layout"]], inst)
        for k, (label, run) in enumerate(runs.items()):
            for f in sorted((Path(run) / "evidence").glob(f"*{iid}_s*_r0.msgpack"))[:1]:  # its first draw
                doc = read(f)
                p = np.array(doc["path"])
                ok = doc["outcome"]["metrics"].get("success") if doc["outcome"]["metrics"] else None
                ax.plot(p[:, 0], p[:, 1], color=colors[k % 4], lw=1.2,
                        label=f"{label}: {'success' if ok else 'fail, ' + doc['outcome']['status']}".strip(': '))
        ax.set_title(f"{iid}: {inst['instruction'][:60]}...", fontsize=6)
        ax.legend(fontsize=5, loc="lower right")
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    fig.tight_layout()
    path = Path(out) / name
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path
