"""Rendering: an RGB frame of one environment state (matplotlib 3D) and rollout GIF / MP4 files.

Arms are drawn as polylines coloured per arm, drawn thick red when the arm is in an entangled
pair (|Lk| >= lk_entangled); obstacles as translucent spheres, targets as stars (green when all
of that task's processes are done, orange when its current process is assigned, grey otherwise).
"""

from __future__ import annotations

import os

import numpy as np


def _figure(size):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt, plt.figure(figsize=size, dpi=80)


def render(env, state, size=(6.0, 5.0), title: str | None = None) -> np.ndarray:
    """(H, W, 3) uint8 RGB frame of an unbatched env state (brax State or EnvState)."""
    s = getattr(state, "pipeline_state", state)
    plt, fig = _figure(size)
    ax = fig.add_subplot(projection="3d")
    x = np.asarray(s.rod.x)
    pairs = np.asarray(s.topo.pairs)
    tangled = pairs.any(axis=1)
    cmap = plt.get_cmap("tab10")
    for j, arm in enumerate(x):
        ax.plot(arm[:, 0], arm[:, 1], arm[:, 2], color="red" if tangled[j] else cmap(j % 10), lw=4 if tangled[j] else 2)
        ax.scatter(*arm[0], color="k", s=12)
    ob = s.layout.obstacles
    u, v = np.mgrid[0 : 2 * np.pi : 12j, 0 : np.pi : 7j]
    for c, r, a in zip(np.asarray(ob.center), np.asarray(ob.radius), np.asarray(ob.active)):
        if a:
            ax.plot_surface(c[0] + r * np.cos(u) * np.sin(v), c[1] + r * np.sin(u) * np.sin(v), c[2] + r * np.cos(v),
                            color="grey", alpha=0.35, linewidth=0)
    n_proc = np.asarray(env.spec.n_processes)
    current = np.asarray(s.tasks.current)
    busy = set(int(k) for k in np.asarray(s.tasks.assignment) if k >= 0)
    for k, p in enumerate(np.asarray(s.layout.targets)):
        colour = "green" if current[k] >= n_proc[k] else "orange" if k in busy else "grey"
        ax.scatter(*p, marker="*", s=120, color=colour)
    lo, hi = np.asarray(s.layout.workspace.lo), np.asarray(s.layout.workspace.hi)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(hi - lo)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    status = ("SAFE", "WARNING", "ENTANGLED")[int(s.topo.status)]
    ax.set_title(title or f"t = {int(s.t) * env.control_dt:.2f} s   TP = {float(s.topo.tp):.2f}   {status}", fontsize=9)
    fig.tight_layout()
    fig.canvas.draw()
    frame = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return frame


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


def save_rollout(env, states, path: str, every: int = 1, fps: int = 10) -> str:
    """Render a list of unbatched states (every ``every``-th) and write them to ``path``."""
    frames = [render(env, s) for s in states[::every]]
    return save_video(frames, path, fps=fps)
