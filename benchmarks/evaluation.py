"""Speed of exact policy evaluation on large sparse Garnet CMDPs.

    python benchmarks/evaluation.py [--sizes 20000 100000] [--repeats 3]

Prints, per S: build time of the model, median evaluation time over the repeats, and the
agreement of the two ways of computing J (d0 @ V and <d, r> / (1 - gamma)).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from lexi_tabular import evaluate
from lexi_tabular.generators import garnet


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 20000, 100000])
    ap.add_argument("--A", type=int, default=10)
    ap.add_argument("--K", type=int, default=3)
    ap.add_argument("--gamma", type=float, default=0.99)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    print(f"{'S':>8} {'build s':>8} {'eval s (median)':>16} {'|J - <d,r>/(1-g)|':>18}")
    for S in args.sizes:
        t0 = time.perf_counter()
        m = garnet(S, args.A, 5, K=args.K, gamma=args.gamma, rng=0, sparse=True)
        build = time.perf_counter() - t0
        pi = np.random.default_rng(1).dirichlet(np.ones(args.A), size=S)
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            v = evaluate(m, pi)
            times.append(time.perf_counter() - t0)
        gap = abs(v.J_r - np.sum(v.occupancy * m.r) / (1 - m.gamma))
        print(f"{S:>8} {build:>8.2f} {np.median(times):>16.3f} {gap:>18.2e}", flush=True)


if __name__ == "__main__":
    main()
