"""Rendering: an RGB frame of one environment state (matplotlib 3D) and rollout GIF / MP4 files.

Each arm has its colour (tab10 without red); the arms of a tangled pair (|Lk| >= lk_entangled) are drawn
thick red while it lasts. A target is drawn as a star in the colour of the arm working on it
(grey when no arm is), with its task's finished processes as "k/P" beside it, and as a green
check mark once all of them are done. Obstacles are translucent spheres. The title gives the
time, TP, the topology status and the completion; a legend names the arms and the symbols.
"""

from __future__ import annotations

import os

import numpy as np


def _figure(size):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt, plt.figure(figsize=size, dpi=80)


def render(env, state, size=(6.4, 5.2), title: str | None = None) -> np.ndarray:
    """(H, W, 3) uint8 RGB frame of an unbatched env state (brax State or EnvState)."""
    from matplotlib.lines import Line2D

    s = getattr(state, "pipeline_state", state)
    plt, fig = _figure(size)
    ax = fig.add_subplot(projection="3d")
    x = np.asarray(s.rod.x)
    pairs = np.asarray(s.topo.pairs)
    tangled = pairs.any(axis=1)
    cmap = plt.get_cmap("tab10")
    palette = [cmap(i) for i in (0, 1, 2, 4, 5, 6, 8, 9, 7)]  # tab10 without its red, which marks tangles
    colour = [palette[j % len(palette)] for j in range(len(x))]
    for j, arm in enumerate(x):
        ax.plot(arm[:, 0], arm[:, 1], arm[:, 2], color="red" if tangled[j] else colour[j], lw=4.5 if tangled[j] else 2)
        ax.scatter(*arm[0], color="k", s=12)
        ax.scatter(*arm[-1], color=colour[j], s=14)
    ob = s.layout.obstacles
    u, v = np.mgrid[0 : 2 * np.pi : 12j, 0 : np.pi : 7j]
    for c, r, a in zip(np.asarray(ob.center), np.asarray(ob.radius), np.asarray(ob.active)):
        if a:
            ax.plot_surface(c[0] + r * np.cos(u) * np.sin(v), c[1] + r * np.sin(u) * np.sin(v), c[2] + r * np.cos(v),
                            color="grey", alpha=0.35, linewidth=0)
    n_proc = np.asarray(env.spec.n_processes)
    current = np.asarray(s.tasks.current)
    worker = {int(k): j for j, k in enumerate(np.asarray(s.tasks.assignment)) if k >= 0}
    for k, p in enumerate(np.asarray(s.layout.targets)):
        if current[k] >= n_proc[k]:
            ax.scatter(*p, marker="$\\checkmark$", s=160, color="green")
        else:
            ax.scatter(*p, marker="*", s=140, color=colour[worker[k]] if k in worker else "grey",
                       edgecolors="k", linewidths=0.5)
        ax.text(p[0], p[1], p[2], f"  {min(int(current[k]), int(n_proc[k]))}/{int(n_proc[k])}", fontsize=7)
    lo, hi = np.asarray(s.layout.workspace.lo), np.asarray(s.layout.workspace.hi)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(hi - lo)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    status = ("SAFE", "WARNING", "ENTANGLED")[int(s.topo.status)]
    done = int(np.sum(np.minimum(current, n_proc)))
    ax.set_title(title or f"t = {int(s.t) * env.control_dt:.2f} s   TP = {float(s.topo.tp):.2f}   {status}   "
                          f"processes done {done}/{int(np.sum(n_proc))}", fontsize=9)
    handles = [Line2D([], [], color=colour[j], lw=2, label=f"arm {j}") for j in range(len(x))]
    handles += [Line2D([], [], color="red", lw=4.5, label="tangled pair"),
                Line2D([], [], color="grey", marker="*", ls="", ms=9, label="target (arm's colour: assigned)"),
                Line2D([], [], color="green", marker="$\\checkmark$", ls="", ms=9, label="task done")]
    fig.legend(handles=handles, loc="lower left", fontsize=6.5, ncol=3, frameon=False)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    fig.canvas.draw()
    frame = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return frame


def motion_frames(states, n: int) -> list[int]:
    """Indices of ``n`` frames (or all, if fewer) spread evenly over the arms' accumulated motion
    (the summed node displacement between consecutive states) rather than over time, so that a
    rollout whose second half barely moves spends its frames where the arms move; the first and
    the last state are always included. With no motion the frames are spread over time."""
    t = len(states)
    if t <= n:
        return list(range(t))
    x = np.stack([np.asarray(getattr(s, "pipeline_state", s).rod.x) for s in states])
    step = np.linalg.norm(np.diff(x, axis=0), axis=-1).sum(axis=(1, 2))
    cum = np.concatenate([[0.0], np.cumsum(step)])
    # n - 1 frames at even steps of accumulated motion (the first is state 0), plus the last state
    picks = set(np.searchsorted(cum, np.linspace(0.0, cum[-1], n)[:-1], side="left").tolist()) | {t - 1}
    for i in np.linspace(0, t - 1, n).round().astype(int):  # where fast motion (or none) merged picks: fill in time
        if len(picks) >= n:
            break
        picks.add(int(i))
    return sorted(int(i) for i in picks)


def save_video(frames, path: str, fps: int = 10) -> str:
    """Write RGB frames to ``path`` (.gif with Pillow, .mp4 with ffmpeg if available)."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    if path.endswith(".mp4"):
        import matplotlib.animation as animation

        plt, fig = _figure((frames[0].shape[1] / 80, frames[0].shape[0] / 80))
        img = fig.figimage(frames[0])
        writer = animation.FFMpegWriter(fps=fps)
        with writer.saving(fig, path, dpi=80):
            for f in frames:
                img.set_data(f)
                writer.grab_frame()
        plt.close(fig)
        return path
    from PIL import Image

    images = [Image.fromarray(np.asarray(f)) for f in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    return path


def save_rollout(env, states, path: str, frames: int = 40, fps: int = 6) -> str:
    """Render ``frames`` of a list of unbatched states, chosen by ``motion_frames``, and write
    them to ``path``."""
    return save_video([render(env, states[i]) for i in motion_frames(states, frames)], path, fps=fps)
