"""Column generation before and after stabilised pricing and warm-started solves:
``python benchmarks/column_generation.py [--large] [--modes before after]``.

Problems (garnet, branching 5, gamma = 0.95, sparse ``P``, thresholds half way between
each cost's least value and the reward-greedy policy's, as benchmarks/solvers.py):

* ``K=1 S=20000 A=4``: ``solve_cmdp(..., backend="decomposition")``;
* ``lex K=3 S=10000 A=10`` and, with ``--large``, ``lex K=3 S=100000 A=10``:
  ``solve_lexicographic(..., on_infeasible="relax", backend="decomposition")``.

Modes: ``before`` is ``ColumnPool(smoothing=0, fast_solves=False)``, the previous code path
(pricing by ``evaluation.policy_iteration``, occupancies by ``evaluation.occupancy``, both
GMRES(60) from a cold start, master duals as they come); ``after`` the defaults
(Wentges smoothing 0.5, the pool's warm-started BiCGSTAB solves). Each row gives the wall
time, the rounds (``rounds_total`` for the lexicographic solves), J_r, and where the time
went: pricing (policy iteration), column occupancies, the master LP and the rest (policy
recovery, exact evaluation). Run with ``OMP_NUM_THREADS=1`` (set here unless given).
"""

from __future__ import annotations

import argparse
import os
import time
import warnings
from collections import defaultdict

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from lexi_tabular.solvers import ColumnPool  # noqa: E402


class TimedPool(ColumnPool):
    """A :class:`ColumnPool` that adds up the time of pricing, occupancies and masters."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.seconds: dict[str, float] = defaultdict(float)

    def _timed(self, key, fn, *args):
        t0 = time.perf_counter()
        out = fn(*args)
        self.seconds[key] += time.perf_counter() - t0
        return out

    def _price(self, nu, a0):
        return self._timed("pricing", super()._price, nu, a0)

    def _add(self, a, system=None):
        return self._timed("occupancy", super()._add, a, system)

    def _master(self, g, C, b, phase1):
        return self._timed("master", super()._master, g, C, b, phase1)


def model(S: int, A: int, K: int, seed: int = 0):
    from lexi_tabular.evaluation import evaluate, value_iteration
    from lexi_tabular.generators import garnet

    m = garnet(S, A, 5, K=K, gamma=0.95, rng=seed, sparse=True)
    _, pi_g = value_iteration(m, tol=1e-8)
    greedy = evaluate(m, pi_g).J_c
    lo = np.array(
        [m.d0 @ value_iteration(m, j, maximize=False, tol=1e-10)[0].min(axis=1) for j in range(K)]
    )
    return m.with_thresholds(lo + 0.5 * (greedy - lo))


def run(problem: tuple[str, int, int, int], mode: str) -> str:
    from lexi_tabular.solvers import solve_cmdp
    from lexi_tabular.solvers.lexicographic import HeldRowStages, run_stages

    kind, S, A, K = problem
    m = model(S, A, K)
    opts = dict(smoothing=0.0, fast_solves=False) if mode == "before" else {}
    pool = TimedPool(m, **opts)
    t0 = time.perf_counter()
    if kind == "K=1":
        sol = solve_cmdp(m, backend="decomposition", program=pool)
        rounds = sol.info["rounds"]
    else:
        stages = HeldRowStages(m, None, pool=pool)
        sol = run_stages(m, stages, tuple(range(K)), m.kappa, 0.0, "relax").solution
        rounds = sol.info["rounds_total"]
    dt = time.perf_counter() - t0
    sec = pool.seconds
    rest = dt - sum(sec.values())
    return (
        f"| {kind:3s} | {S:6d} | {A:2d} | {mode:6s} | {dt:8.1f} | {rounds:6d} | {sol.J_r:.10f} | "
        f"{sec['pricing']:7.1f} | {sec['occupancy']:7.1f} | {sec['master']:6.2f} | {rest:5.1f} |"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--modes", nargs="+", default=["before", "after"])
    ap.add_argument("--large", action="store_true", help="add the K = 3 solve at S = 100000")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    problems = [("K=1", 20000, 4, 1), ("lex", 10000, 10, 3)]
    if args.large:
        problems.append(("lex", 100000, 10, 3))
    print(f"OMP_NUM_THREADS={os.environ['OMP_NUM_THREADS']}")
    print(
        "| problem | S | A | mode | total s | rounds | J_r | pricing s | occupancy s | "
        "master s | rest s |"
    )
    for problem in problems:
        for mode in args.modes:
            print(run(problem, mode), flush=True)


if __name__ == "__main__":
    main()
