"""Throughput of S_topo (Lk matrix, writhes, TP, status) over batches of environments.

For N arms of M nodes each and batch sizes B, times ``jit(vmap(topo_features))`` (exact
two-atan2 form, and the paper's midpoint form) and reports environment-evaluations per second
and compile time. The peer, on the same curves in the same run, is PyElastica's numba
Klenin-Langowski kernels (``elastica.rod.knot_theory``: ``_compute_writhe`` for the N writhes and
``_compute_link`` for the N(N-1)/2 pairs of each environment), printed as a ratio; its values
are also compared with ours. Run: ``python bench/topology.py [--out results.json]``.
"""

from __future__ import annotations

import argparse
import itertools
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import csv_ints, hardware, time_compiled, write_json  # noqa: E402

from tamarl_jax.topology import TopoConfig, topo_features  # noqa: E402


def random_arms(batch: int, n_arms: int, n_nodes: int, seed: int = 0, length: float = 0.5) -> np.ndarray:
    """Smoothly bent arms hanging from a grid of mounts on z = 0 (metres), shape (B, N, M, 3)."""
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(n_arms)))
    grid = np.stack(np.meshgrid(np.arange(side), np.arange(side), indexing="ij"), -1).reshape(-1, 2)[:n_arms]
    bases = np.concatenate([grid * 0.12, np.zeros((n_arms, 1))], -1)
    ds = length / (n_nodes - 1)
    tangent = np.zeros((batch, n_arms, n_nodes - 1, 3))
    tangent[..., 2] = -1.0
    bend = np.cumsum(rng.normal(scale=0.25, size=(batch, n_arms, n_nodes - 1, 3)), axis=2)
    tangent = tangent + bend * 0.3
    tangent /= np.linalg.norm(tangent, axis=-1, keepdims=True)
    nodes = np.concatenate([np.zeros((batch, n_arms, 1, 3)), np.cumsum(tangent * ds, axis=2)], axis=2)
    return nodes + bases[None, :, None, :]


def jax_fn(method: str):
    cfg = TopoConfig()

    def one(arms, br):
        f = topo_features(arms, br, cfg, method=method)
        return f.lk, f.wr, f.tp, f.status

    return jax.jit(jax.vmap(one))


def peer_eval(arms: np.ndarray):
    """PyElastica's numba kernels on the same batch: (seconds, lk (B, P), wr (B, N))."""
    from elastica.rod.knot_theory import _compute_link, _compute_writhe

    b, n, m, _ = arms.shape
    pairs = list(itertools.combinations(range(n), 2))
    jj = np.array([p[0] for p in pairs])
    kk = np.array([p[1] for p in pairs])
    lines = np.ascontiguousarray(arms.transpose(0, 1, 3, 2))
    ca = np.ascontiguousarray(lines[:, jj].reshape(-1, 3, m))
    cb = np.ascontiguousarray(lines[:, kk].reshape(-1, 3, m))
    cw = np.ascontiguousarray(lines.reshape(-1, 3, m))
    _compute_link(ca[:2], cb[:2])
    _compute_writhe(cw[:2])
    t0 = time.perf_counter()
    lk = _compute_link(ca, cb)
    wr = _compute_writhe(cw)
    secs = time.perf_counter() - t0
    return secs, lk.reshape(b, len(pairs)), wr.reshape(b, n), jj, kk


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n-arms", default="4,6,10")
    ap.add_argument("--nodes", default="21,41")
    ap.add_argument("--batch-sizes", default="1,64,1024,4096")
    ap.add_argument("--methods", default="exact,midpoint")
    ap.add_argument("--peer-batch", type=int, default=1024, help="batch for the PyElastica peer (0: no peer)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)

    hw = hardware()
    print(f"# S_topo benchmark on {hw['device']} ({hw['backend']}), JAX {hw['jax']}, {hw['cpu_count']} CPU cores")
    rows = []
    peers = {}
    try:
        import elastica  # noqa: F401
        have_peer = args.peer_batch > 0
    except ImportError:
        have_peer = False
        print("# PyElastica not importable here: peer skipped")
    print(f"{'N':>3} {'M':>3} {'method':>8} {'batch':>6} {'compile_s':>9} {'ms/call':>9} {'env-evals/s':>12} {'x peer':>7}")
    for n, m in itertools.product(csv_ints(args.n_arms), csv_ints(args.nodes)):
        peer_rate = None
        if have_peer:
            arms_p = random_arms(args.peer_batch, n, m, seed=1)
            secs, lk_p, wr_p, jj, kk = peer_eval(arms_p)
            peer_rate = args.peer_batch / secs
            lk, wr, _, _ = jax_fn("exact")(jnp.asarray(arms_p, jnp.float32), jnp.zeros((args.peer_batch,), jnp.int32))
            lk = np.asarray(lk)[:, jj, kk]
            diff = float(max(np.max(np.abs(lk - lk_p)), np.max(np.abs(np.asarray(wr) - wr_p))))
            peers[f"{n}x{m}"] = {"batch": args.peer_batch, "env_evals_per_s": peer_rate, "max_abs_diff_vs_exact_f32": diff}
            print(f"{n:>3} {m:>3} {'peer':>8} {args.peer_batch:>6} {'-':>9} {1e3 * secs:>9.2f} {peer_rate:>12.0f}   (PyElastica numba, max |diff| vs ours {diff:.1e})")
        for method in args.methods.split(","):
            fn = jax_fn(method)
            for b in csv_ints(args.batch_sizes):
                arms = jnp.asarray(random_arms(b, n, m), jnp.float32)
                br = jnp.zeros((b,), jnp.int32)
                compile_s, per_call = time_compiled(fn, arms, br)
                rate = b / per_call
                ratio = rate / peer_rate if peer_rate else None
                rows.append({"n_arms": n, "n_nodes": m, "method": method, "batch": b, "compile_s": compile_s,
                             "seconds_per_call": per_call, "env_evals_per_s": rate, "ratio_vs_peer": ratio})
                rs = f"{ratio:>7.1f}" if ratio else f"{'-':>7}"
                print(f"{n:>3} {m:>3} {method:>8} {b:>6} {compile_s:>9.2f} {1e3 * per_call:>9.3f} {rate:>12.0f} {rs}")
    result = {"hardware": hw, "rows": rows, "peer": peers}
    write_json(args.out, result)
    return result


if __name__ == "__main__":
    main()
