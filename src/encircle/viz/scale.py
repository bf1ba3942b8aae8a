"""The run's figures and animation when there are too many agents (or records) to draw each one: the same
file names as :mod:`encircle.viz.plots` / :mod:`encircle.viz.animate`, drawn from a
:class:`~encircle.sim.reduce.FigureData` (percentiles over all agents per record, the closest distance,
a sample of agents, a density of where the agents flew), so a 10,000-agent run's figures take seconds and
stay readable. ``sim.output.write_run`` picks them above ``PER_AGENT_MAX`` agents or ``MAX_POINTS``
records, and for every streamed log."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import LogNorm

from encircle.viz.plots import GROUP_COLORS, draw_min_distance

if TYPE_CHECKING:
    from encircle.sim.log import SimResult
    from encircle.sim.reduce import FigureData

BINS = 300  # density image: cells along the longer side


def _color(m, i):
    g = m.group_of[i]
    return GROUP_COLORS[g % 10] if g >= 0 else (0.3, 0.3, 0.3)


def _extent(d: FigureData, pad: float = 3.0) -> tuple[float, float, float, float]:
    """east_min, east_max, north_min, north_max over every frame of every agent and target."""
    e = np.concatenate([d.frame_pos[:, :, 1].ravel(), d.frame_targets[:, :, 1].ravel(), d.start_pos[:, 1]])
    n = np.concatenate([d.frame_pos[:, :, 0].ravel(), d.frame_targets[:, :, 0].ravel(), d.start_pos[:, 0]])
    e, n = e[np.isfinite(e)], n[np.isfinite(n)]
    return float(e.min() - pad), float(e.max() + pad), float(n.min() - pad), float(n.max() + pad)


def _bins(ext) -> tuple[int, int]:
    w, h = ext[1] - ext[0], ext[3] - ext[2]
    s = max(w, h) / BINS
    return max(1, int(np.ceil(w / s))), max(1, int(np.ceil(h / s)))


def _density(east, north, ext, bins) -> np.ndarray:
    ok = np.isfinite(east) & np.isfinite(north)
    H, _, _ = np.histogram2d(north[ok], east[ok], bins=(bins[1], bins[0]), range=((ext[2], ext[3]), (ext[0], ext[1])))
    return H


def _note(res: SimResult, d: FigureData) -> str:
    return f"{res.mission.n} agents: percentiles over all, {len(d.sample)} drawn"


def plot_trajectories(res: SimResult, d: FigureData, path: Path) -> None:
    m = res.mission
    ext = _extent(d)
    bins = _bins(ext)
    H = _density(d.frame_pos[:, :, 1].ravel(), d.frame_pos[:, :, 0].ravel(), ext, bins)
    fig, ax = plt.subplots(figsize=(7, 7))
    if H.max() > 0:
        im = ax.imshow(H, origin="lower", extent=ext, cmap="Greys", norm=LogNorm(vmin=1, vmax=H.max()), aspect="equal")
        fig.colorbar(im, ax=ax, shrink=0.7, label="agent-frames per cell")
    for j in range(d.target_pos.shape[1]):
        ax.plot(d.target_pos[:, j, 1], d.target_pos[:, j, 0], "k--", lw=0.6)
    M = d.target_pos.shape[1]
    ms = 12.0 if M <= 20 else max(2.0, 12.0 * (20 / M) ** 0.5)  # many targets: small, so the density shows
    ax.plot(d.target_pos[-1, :, 1], d.target_pos[-1, :, 0], "*", color="tab:red", ms=ms, alpha=0.8)
    for q, i in enumerate(d.sample):
        c = _color(m, i)
        ax.plot(d.pos[:, q, 1], d.pos[:, q, 0], color=c, lw=1.2)
        ax.plot(d.pos[0, q, 1], d.pos[0, q, 0], "o", color=c, mfc="none")
        ax.plot(d.pos[-1, q, 1], d.pos[-1, q, 0], "o", color=c)
        ax.plot(d.slot_end[q, 1], d.slot_end[q, 0], "x", color=c)
        ax.annotate(m.ids[i], (d.pos[0, q, 1], d.pos[0, q, 0]), fontsize=6, textcoords="offset points", xytext=(3, -8))
    ax.set_xlim(ext[0], ext[1])
    ax.set_ylim(ext[2], ext[3])
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.grid(alpha=0.3)
    ax.set_title(f"{m.scenario.name}: where the {m.n} agents flew (density); {len(d.sample)} agents drawn", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _bands(ax, t, pct, labels, color="k"):
    styles = ["-", "--", ":"]
    for c in range(pct.shape[1]):
        ax.plot(t, pct[:, c], styles[c % 3], color=color, lw=1.3, label=labels[c])


def plot_speeds(res: SimResult, d: FigureData, path: Path) -> None:
    m = res.mission
    fig, ax = plt.subplots(figsize=(8, 3.6))
    for q, i in enumerate(d.sample):
        ax.plot(d.t, d.speed[:, q], lw=0.6, alpha=0.6, color=_color(m, i))
    _bands(ax, d.t, d.speed_pct, ["median", "p95", "max"])
    cap = m.scenario.phases[0].speed_cap_mps
    if cap:
        ax.axhline(cap, color="r", ls=":", lw=1, label="cap")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("speed (m/s)")
    ax.set_title(f"speed: {_note(res, d)} (thin)", fontsize=9)
    ax.legend(fontsize=7, loc="upper right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_tracking_errors(res: SimResult, d: FigureData, path: Path) -> None:
    m = res.mission
    fig, ax = plt.subplots(figsize=(8, 3.6))
    for q, i in enumerate(d.sample):
        if m.hunter[i]:
            ax.plot(d.t, d.track_err[:, q], lw=0.6, alpha=0.6, color=_color(m, i))
    _bands(ax, d.t, d.err_pct, ["median", "p95", "max"])
    ax.axhline(m.scenario.metrics.encirclement_threshold_m, color="r", ls=":", lw=1, label="threshold")
    ax.set_yscale("symlog", linthresh=0.1)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("tracking error (m)")
    ax.set_title(f"tracking error (agent − slot) of the hunters: {_note(res, d)}", fontsize=9)
    ax.legend(fontsize=7, loc="upper right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_attitude(res: SimResult, d: FigureData, path: Path) -> None:
    m = res.mission
    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    for q, i in enumerate(d.sample):
        axes[0].plot(d.t, np.rad2deg(d.roll[:, q]), lw=0.6, color=_color(m, i))
        axes[0].plot(d.t, np.rad2deg(d.pitch[:, q]), lw=0.6, ls="--", color=_color(m, i))
    axes[0].set_ylabel("roll —, pitch -- (deg)")
    _bands(axes[1], d.t, np.rad2deg(d.tilt_pct), ["p95", "max"])
    axes[1].set_ylabel("max(|roll|, |pitch|) (deg)")
    axes[1].set_xlabel("t (s)")
    axes[1].legend(fontsize=7, loc="upper right")
    st = np.rad2deg(res.max_attitude_step)
    axes[0].set_title(
        f"roll and pitch ({m.scenario.vehicle.model}), {len(d.sample)} agents; over all {m.n}: below; "
        f"largest 250 Hz step: roll {st[0]:.2f}°, pitch {st[1]:.2f}°",
        fontsize=8,
    )
    for a in axes:
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_min_distance(res: SimResult, d: FigureData, path: Path) -> None:
    curves = []
    if d.n > 1:
        curves = [
            (d.nn_min, "min pair distance", {"color": "k", "lw": 1.2}),
            (d.nn_p5, "5th percentile of nearest distance", {"color": "0.5", "lw": 1}),
        ]
    draw_min_distance(res, d.t, curves, path)


def write_scale_figures(res: SimResult, d: FigureData, folder: Path) -> list[Path]:
    folder = Path(folder)
    out = []
    for name, fn in [
        ("trajectories.png", plot_trajectories),
        ("speeds.png", plot_speeds),
        ("tracking_error.png", plot_tracking_errors),
        ("attitude.png", plot_attitude),
        ("min_distance.png", plot_min_distance),
    ]:
        fn(res, d, folder / name)
        out.append(folder / name)
    return out


def write_scale_animation(res: SimResult, d: FigureData, path: Path, fps: int = 8, progress=None) -> Path:
    """Top-down animation: the density of all agents per frame, the sampled agents with trails, the
    targets, and the agents within Rc of another in red. The axes are drawn once; each frame redraws only
    what moves (blitting) and goes to the GIF through Pillow."""
    from PIL import Image

    m = res.mission
    ext = _extent(d)
    bins = _bins(ext)
    F = len(d.frame_t)
    fig, ax = plt.subplots(figsize=(5.5, 5.5), dpi=80)
    H0 = _density(d.frame_pos[0, :, 1], d.frame_pos[0, :, 0], ext, bins)
    vmax = max(2.0, float(np.percentile(H0[H0 > 0], 99)) if (H0 > 0).any() else 2.0)
    im = ax.imshow(H0, origin="lower", extent=ext, cmap="Greys", norm=LogNorm(vmin=1, vmax=vmax), aspect="equal", animated=True)
    colors = [_color(m, i) for i in d.sample]
    dots = ax.scatter(d.frame_pos[0, d.sample, 1], d.frame_pos[0, d.sample, 0], c=colors, s=16, zorder=3, animated=True)
    near = ax.scatter(np.zeros(0), np.zeros(0), c="r", s=2, zorder=2, animated=True)
    tg = ax.scatter(d.frame_targets[0, :, 1], d.frame_targets[0, :, 0], c="k", marker="*", s=20, zorder=2, animated=True)
    trails = [ax.plot([], [], color=c, lw=0.8, alpha=0.8, animated=True)[0] for c in colors]
    ax.set_xlim(ext[0], ext[1])
    ax.set_ylim(ext[2], ext[3])
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    title = ax.set_title(" ", fontsize=8)
    title.set_animated(True)
    fig.tight_layout()
    fig.canvas.draw()
    background = fig.canvas.copy_from_bbox(fig.bbox)  # type: ignore[attr-defined]
    Rc = m.scenario.max_Rc_m
    ntrail = 12
    frames = []
    for f in range(F):
        P = d.frame_pos[f]
        im.set_data(_density(P[:, 1], P[:, 0], ext, bins))
        dots.set_offsets(P[d.sample][:, [1, 0]])
        close = d.frame_nn[f] < Rc
        near.set_offsets(P[close][:, [1, 0]] if close.any() else np.zeros((0, 2)))
        tg.set_offsets(d.frame_targets[f][:, [1, 0]])
        lo = max(0, f - ntrail)
        for q, tr in enumerate(trails):
            i = d.sample[q]
            tr.set_data(d.frame_pos[lo : f + 1, i, 1], d.frame_pos[lo : f + 1, i, 0])
        title.set_text(
            f"{m.scenario.name}  t = {d.frame_t[f]:5.1f} s  {m.n} agents, {int(close.sum())} within Rc  "
            f"min dist {float(np.min(d.frame_nn[f])):.2f} m"
        )
        fig.canvas.restore_region(background)  # type: ignore[attr-defined]
        for a in (im, near, tg, *trails, dots, title):
            ax.draw_artist(a)
        rgb = np.asarray(fig.canvas.buffer_rgba())[:, :, :3]  # type: ignore[attr-defined]
        frames.append(Image.fromarray(np.ascontiguousarray(rgb)).convert("P", palette=Image.Palette.ADAPTIVE))
        if progress is not None:
            progress(f + 1, F)
    plt.close(fig)
    frames[0].save(str(path), save_all=True, append_images=frames[1:], duration=int(1000 / fps), loop=0)
    return Path(path)
