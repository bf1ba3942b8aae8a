"""The paper's figures from a run: trajectories (Fig. 3a), speeds per group (Fig. 4), tracking errors
total/X/Y per group (Fig. 7), roll and pitch (Fig. 8), and the minimum pair distance over time."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import ListedColormap

if TYPE_CHECKING:
    from encircle.sim.log import SimResult

_TAB10 = cast(ListedColormap, plt.get_cmap("tab10"))  # tab10 is a ListedColormap (get_cmap's stub: Colormap)
GROUP_COLORS = cast("tuple[tuple[float, float, float], ...]", _TAB10.colors)  # its 10 RGB triples (stub: ArrayLike)


def _agent_color(m, i):
    g = m.group_of[i]
    return GROUP_COLORS[g % 10] if g >= 0 else (0.3, 0.3, 0.3)


def plot_trajectories(res: SimResult, path: Path) -> None:
    m, log = res.mission, res.log
    fig, ax = plt.subplots(figsize=(7, 7))
    for j, tid in enumerate(m.target_ids):
        tp = log.target_pos[:, j]
        ax.plot(tp[:, 1], tp[:, 0], "k--", lw=1)
        ax.plot(tp[-1, 1], tp[-1, 0], "k*", ms=12)
        ax.annotate(tid, (tp[-1, 1], tp[-1, 0]), textcoords="offset points", xytext=(6, 6))
    for i in range(m.n):
        c = _agent_color(m, i)
        ax.plot(log.pos[:, i, 1], log.pos[:, i, 0], color=c, lw=1.4)
        ax.plot(log.pos[0, i, 1], log.pos[0, i, 0], "o", color=c, mfc="none")
        ax.plot(log.pos[-1, i, 1], log.pos[-1, i, 0], "o", color=c)
        ax.annotate(m.ids[i], (log.pos[0, i, 1], log.pos[0, i, 0]), fontsize=7, textcoords="offset points", xytext=(3, -9))
        if m.hunter[i]:
            ax.plot(log.slot[-1, i, 1], log.slot[-1, i, 0], "x", color=c)
    for gi, g in enumerate(m.groups):
        ax.plot([], [], color=GROUP_COLORS[gi % 10], label=f"{g.id} → {m.target_ids[g.target]}")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(f"{m.scenario.name}: trajectories (o start, ● end, x final slot)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_speeds(res: SimResult, path: Path) -> None:
    m, log = res.mission, res.log
    ng = max(len(m.groups), 1)
    fig, axes = plt.subplots(ng, 1, figsize=(8, 2.4 * ng), sharex=True, squeeze=False)
    sp = np.linalg.norm(log.vel, axis=2)
    for gi, g in enumerate(m.groups):
        ax = axes[gi, 0]
        for i in g.members:
            ax.plot(log.t, sp[:, i], lw=1, label=m.ids[i])
        cap = m.scenario.phases[0].speed_cap_mps
        if cap:
            ax.axhline(cap, color="r", ls=":", lw=1, label="cap")
        ax.set_ylabel("speed (m/s)")
        ax.set_title(f"group {g.id}", fontsize=9)
        ax.legend(fontsize=7, ncol=6, loc="upper right")
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_tracking_errors(res: SimResult, path: Path) -> None:
    m, log = res.mission, res.log
    ng = max(len(m.groups), 1)
    fig, axes = plt.subplots(3, ng, figsize=(4.2 * ng, 7), sharex=True, squeeze=False)
    d = log.pos[:, :, :2] - log.slot[:, :, :2]
    thr = m.scenario.metrics.encirclement_threshold_m
    for gi, g in enumerate(m.groups):
        for i in g.members:
            axes[0, gi].plot(log.t, log.track_err[:, i], lw=1, label=m.ids[i])
            axes[1, gi].plot(log.t, d[:, i, 0], lw=1)
            axes[2, gi].plot(log.t, d[:, i, 1], lw=1)
        axes[0, gi].axhline(thr, color="r", ls=":", lw=1)
        axes[0, gi].set_title(f"group {g.id}", fontsize=9)
        axes[0, gi].legend(fontsize=7)
        for r, lab in enumerate(["total (m)", "north / X (m)", "east / Y (m)"]):
            axes[r, gi].grid(alpha=0.3)
            if gi == 0:
                axes[r, gi].set_ylabel(lab)
        axes[2, gi].set_xlabel("t (s)")
    fig.suptitle("tracking error (agent − slot)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_attitude(res: SimResult, path: Path) -> None:
    m, log = res.mission, res.log
    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    for i in range(m.n):
        c = _agent_color(m, i)
        axes[0].plot(log.t, np.rad2deg(log.euler[:, i, 0]), lw=0.8, color=c)
        axes[1].plot(log.t, np.rad2deg(log.euler[:, i, 1]), lw=0.8, color=c)
    axes[0].set_ylabel("roll (deg)")
    axes[1].set_ylabel("pitch (deg)")
    axes[1].set_xlabel("t (s)")
    st = np.rad2deg(res.max_attitude_step)
    axes[0].set_title(
        f"roll and pitch ({m.scenario.vehicle.model}); largest 250 Hz step: roll {st[0]:.2f}°, pitch {st[1]:.2f}°", fontsize=9
    )
    for a in axes:
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def draw_min_distance(res: SimResult, t: np.ndarray, curves: list[tuple[np.ndarray, str, dict[str, Any]]], path: Path) -> None:
    """The minimum-distance figure: ``curves`` (values over ``t``, label, line style) against Rs and Rc."""
    a = res.mission.scenario.avoidance
    Rc = res.mission.scenario.max_Rc_m
    fig, ax = plt.subplots(figsize=(8, 3.2))
    for y, label, style in curves:
        ax.plot(t, y, label=label, **style)
    ax.axhline(a.Rs_m, color="r", ls="--", lw=1, label=f"Rs = {a.Rs_m} m")
    ax.axhline(Rc, color="orange", ls=":", lw=1, label=f"Rc = {Rc:g} m")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("distance (m)")
    ax.set_title(f"minimum distance between quadrotors: {res.min_distance_m:.3f} m", fontsize=9)
    ax.set_ylim(0, max(4 * Rc, 1))
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_min_distance(res: SimResult, path: Path) -> None:
    log = res.log
    curves = [(log.nn_dist.min(axis=1), "min pair distance", {"color": "k", "lw": 1.2})] if res.mission.n > 1 else []
    draw_min_distance(res, log.t, curves, path)


def write_figures(res: SimResult, folder: Path) -> list[Path]:
    folder = Path(folder)
    out = []
    for name, fn in [
        ("trajectories.png", plot_trajectories),
        ("speeds.png", plot_speeds),
        ("tracking_error.png", plot_tracking_errors),
        ("attitude.png", plot_attitude),
        ("min_distance.png", plot_min_distance),
    ]:
        fn(res, folder / name)
        out.append(folder / name)
    return out
