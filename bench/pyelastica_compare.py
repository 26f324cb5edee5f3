"""Side-by-side static shapes of the same hanging arm in tamarl_jax.physics and PyElastica: under
gravity alone and under held curvature commands (0.5 and 1.0 x kappa_max, 0.3 of that about the
second axis). Prints JSON with the largest node distance / L (bound 0.01) and both wall times.

    python bench/pyelastica_compare.py [--n-nodes 21] [--t-end 3.0] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from tamarl_jax.physics import reference, validate  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n-nodes", type=int, default=21)
    ap.add_argument("--t-end", type=float, default=3.0, help="PyElastica simulated seconds to equilibrium")
    ap.add_argument("--stub", type=float, default=0.25, help="PyElastica clamp stub length / h")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    if not reference.available():
        print("note: pyelastica (elastica) not importable: comparison skipped")
        return 0
    r = validate.pyelastica(n_nodes=args.n_nodes, t_end=args.t_end, stub=args.stub)
    r["pass"] = r["error"] <= r["bound"]
    s = json.dumps(r, indent=1)
    print(s)
    if args.out:
        with open(args.out, "w") as f:
            f.write(s)
    return 0


if __name__ == "__main__":
    sys.exit(main())
