"""Demo: two hanging arms twisting around each other; prints Lk, Wr, the braid word and TP.

``python -m tamarl_jax.topology.demo [--out DIR] [--turns T]`` prints one line per step and saves
``topology_demo.png`` (the arms at the end, red when entangled, and Lk / |Br| / TP over time).
"""

from __future__ import annotations

import argparse
import os

import jax
import jax.numpy as jnp
import numpy as np

from tamarl_jax.topology import STATUS_NAMES, TopoConfig, braid_init, braid_update, topo_features, word


def twisting_arms(theta: float, n_nodes: int = 21, length: float = 0.5, gap: float = 0.05) -> np.ndarray:
    """Two arms hanging from (+-gap, 0, 0) whose node at depth fraction s is turned by theta * s
    about the vertical axis between them: a double helix of total twist theta (radians). (2, M, 3) m."""
    s = np.linspace(0.0, 1.0, n_nodes)
    ang = theta * s
    arms = []
    for sign in (1.0, -1.0):
        arms.append(np.stack([sign * gap * np.cos(ang), sign * gap * np.sin(ang), -length * s], -1))
    return np.stack(arms)


def run(turns: float = 1.5, steps: int = 60, out: str | None = "demo_out") -> dict:
    cfg = TopoConfig()
    thetas = np.linspace(0.0, 2.0 * np.pi * turns, steps + 1)
    features = jax.jit(lambda a, b: topo_features(a, b, cfg))
    update = jax.jit(braid_update)
    shapes = [jnp.asarray(twisting_arms(t), jnp.float32) for t in thetas]
    braid = braid_init(shapes[0][:, -1, :])
    history = []
    print(f"{'step':>4} {'twist/2pi':>9} {'Lk_01':>8} {'Wr_0':>7} {'Wr_1':>7} {'|Br|':>4} {'TP':>6} status     word")
    for i, arms in enumerate(shapes):
        if i > 0:
            braid = update(braid, arms[:, -1, :])
        f = features(arms, braid.length)
        row = dict(step=i, twist_turns=float(thetas[i] / (2 * np.pi)), lk=float(f.lk[0, 1]),
                   wr=[float(x) for x in f.wr], br=int(f.braid_length), tp=float(f.tp),
                   status=STATUS_NAMES[int(f.status)], word=word(braid))
        history.append(row)
        if i % 5 == 0 or i == steps:
            print(f"{i:>4} {row['twist_turns']:>9.2f} {row['lk']:>8.3f} {row['wr'][0]:>7.3f} {row['wr'][1]:>7.3f} "
                  f"{row['br']:>4} {row['tp']:>6.2f} {row['status']:<10} {row['word']}")
    if out:
        path = save_figure(shapes[-1], history, out, entangled=bool(f.pairs[0, 1]))
        print(f"saved {path}")
    return {"history": history}


def save_figure(arms, history, out: str, entangled: bool) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(out, exist_ok=True)
    fig = plt.figure(figsize=(10, 4.5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    colours = ("tab:red", "darkred") if entangled else ("tab:blue", "tab:green")
    for j, arm in enumerate(np.asarray(arms)):
        ax.plot(arm[:, 0], arm[:, 1], arm[:, 2], "-o" if j == 0 else "--s", ms=2, lw=2, color=colours[j], label=f"arm {j}")
    ax.legend(fontsize=8)
    ax.set_title("arms at the end" + (" (entangled pair in red)" if entangled else ""))
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax2 = fig.add_subplot(1, 2, 2)
    turns = [h["twist_turns"] for h in history]
    ax2.plot(turns, [h["lk"] for h in history], label="Lk_01 (open chains)")
    ax2.plot(turns, [h["br"] for h in history], label="|Br| (tips)")
    ax2.plot(turns, [h["tp"] for h in history], label="TP (eq. 21)")
    ax2.axhline(-0.5, color="grey", ls=":", lw=1)
    ax2.axhline(0.5, color="grey", ls=":", lw=1, label="|Lk| = 0.5 threshold")
    ax2.set_xlabel("applied twist [turns]")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    path = os.path.join(out, "topology_demo.png")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="demo_out", help="folder for the picture ('' to skip)")
    ap.add_argument("--turns", type=float, default=1.5)
    ap.add_argument("--steps", type=int, default=60)
    args = ap.parse_args(argv)
    run(args.turns, args.steps, args.out or None)


if __name__ == "__main__":
    main()
