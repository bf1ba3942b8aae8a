"""Top-down animation of a run (GIF, Pillow writer): agents coloured by group with trails, slots,
targets, and Rs circles around agents that are within Rc of another."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.animation import FuncAnimation, PillowWriter
from matplotlib.collections import EllipseCollection

from encircle.viz.plots import GROUP_COLORS

if TYPE_CHECKING:
    from encircle.sim.log import SimResult


def write_animation(res: SimResult, path: Path, fps: int = 8, max_frames: int = 160, trail_s: float = 6.0, progress=None) -> Path:
    m, log = res.mission, res.log
    K = len(log.t)
    step = max(1, int(np.ceil(K / max_frames)))
    frames = np.arange(0, K, step)
    colors = [GROUP_COLORS[g % 10] if g >= 0 else (0.3, 0.3, 0.3) for g in m.group_of]
    fig, ax = plt.subplots(figsize=(5.5, 5.5))
    allx = np.concatenate([log.pos[:, :, 1].ravel(), log.target_pos[:, :, 1].ravel()])
    ally = np.concatenate([log.pos[:, :, 0].ravel(), log.target_pos[:, :, 0].ravel()])
    pad = 3.0
    ax.set_xlim(allx.min() - pad, allx.max() + pad)
    ax.set_ylim(ally.min() - pad, ally.max() + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.grid(alpha=0.3)
    dots = ax.scatter(log.pos[0, :, 1], log.pos[0, :, 0], c=colors, s=25, zorder=3)
    slots = ax.scatter(log.slot[0, :, 1], log.slot[0, :, 0], c=colors, marker="x", s=20, zorder=2)
    tg = ax.scatter(log.target_pos[0, :, 1], log.target_pos[0, :, 0], c="k", marker="*", s=80, zorder=2)
    trails = [ax.plot([], [], color=colors[i], lw=0.8, alpha=0.7)[0] for i in range(m.n)]
    Rs, Rc = m.scenario.avoidance.Rs_m, m.scenario.max_Rc_m
    rings = EllipseCollection(
        widths=np.full(m.n, 2 * Rs),
        heights=np.full(m.n, 2 * Rs),
        angles=np.zeros(m.n),
        units="xy",
        offsets=log.pos[0][:, [1, 0]],
        offset_transform=ax.transData,
        facecolors="none",
        edgecolors="r",
        linewidths=0.8,
    )
    ax.add_collection(rings)
    title = ax.set_title("")
    dt = log.t[1] - log.t[0] if K > 1 else 0.05
    ntrail = int(trail_s / dt)

    def update(fi):
        k = frames[fi]
        dots.set_offsets(log.pos[k][:, [1, 0]])
        s = log.slot[k][:, [1, 0]]
        slots.set_offsets(np.where(np.isfinite(s), s, -1e6))
        tg.set_offsets(log.target_pos[k][:, [1, 0]])
        lo = max(0, k - ntrail)
        for i, tr in enumerate(trails):
            tr.set_data(log.pos[lo : k + 1, i, 1], log.pos[lo : k + 1, i, 0])
        near = log.nn_dist[k] < Rc
        rings.set_offsets(log.pos[k][:, [1, 0]])
        rings.set_edgecolors([(1, 0, 0, 1.0 if n else 0.0) for n in near])
        title.set_text(f"{m.scenario.name}  t = {log.t[k]:5.1f} s  min dist {log.nn_dist[k].min():.2f} m")
        if progress is not None:
            progress(fi + 1, len(frames))
        return dots, slots, tg, rings, title, *trails

    anim = FuncAnimation(fig, update, frames=len(frames), blit=False)
    anim.save(str(path), writer=PillowWriter(fps=fps), dpi=80)
    plt.close(fig)
    return Path(path)
