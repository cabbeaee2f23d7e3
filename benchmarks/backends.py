"""Which solver backend to use by default: ``python benchmarks/backends.py``.

For each model size, ``solve_cmdp`` (K = 1) and ``solve_lexicographic`` (K = 3,
``on_infeasible="relax"``) through ``backend="lp"`` (the occupancy LP) and
``backend="decomposition"`` (column generation), on the models of
``benchmarks/solvers.py`` (garnet, branching 5, gamma = 0.95, one binding constraint per
cost). Prints one row per (S, A, problem, backend) with the wall time and the final
``J_r``, so both backends can be seen to give the same answer, and the ratio LP /
decomposition. ``backend="auto"`` (``lexi_tabular.solvers.base.AUTO_DECOMPOSITION_STATES``)
switches to column generation on sparse models from the number of states where the ratio
crosses 1 in this table (benchmarks/README.md records the run the rule is taken from).

Each cell runs in a fresh process (``--timeout`` seconds at most; a cell past it prints
``>timeout``). Figures are reported, not asserted.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import time
import warnings

os.environ.setdefault("OMP_NUM_THREADS", "1")


def _cell(S: int, A: int, problem: str, backend: str, sparse: bool | None, q) -> None:
    warnings.simplefilter("ignore")
    import numpy as np

    from lexi_tabular.evaluation import evaluate, value_iteration
    from lexi_tabular.generators import garnet
    from lexi_tabular.solvers import solve_cmdp, solve_lexicographic

    K = 3 if problem == "lexicographic K=3" else 1
    m = garnet(S, A, 5, K=K, gamma=0.95, rng=0, sparse=S > 2000 if sparse is None else sparse)
    _, pi_g = value_iteration(m, tol=1e-8)
    greedy = evaluate(m, pi_g).J_c
    lo = np.array(
        [m.d0 @ value_iteration(m, j, maximize=False, tol=1e-10)[0].min(axis=1) for j in range(K)]
    )
    m = m.with_thresholds(lo + 0.5 * (greedy - lo))
    t0 = time.perf_counter()
    if K == 1:
        sol = solve_cmdp(m, backend=backend)
    else:
        sol = solve_lexicographic(m, on_infeasible="relax", backend=backend).solution
    q.put((time.perf_counter() - t0, float(sol.J_r)))


def measure(S: int, A: int, problem: str, backend: str, timeout: float, sparse=None):
    """``(seconds, J_r)`` of one cell in a fresh process, or ``(None, None)`` past timeout."""
    ctx = mp.get_context("fork")
    q = ctx.Queue()
    p = ctx.Process(target=_cell, args=(S, A, problem, backend, sparse, q))
    p.start()
    p.join(timeout)
    if p.is_alive():
        p.kill()
        p.join()
        return None, None
    return q.get() if not q.empty() else (None, None)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[500, 1000, 2000, 5000, 10000])
    ap.add_argument("--actions", type=int, nargs="+", default=[4, 10])
    ap.add_argument("--problems", nargs="+", default=["solve_cmdp K=1", "lexicographic K=3"])
    ap.add_argument("--timeout", type=float, default=300.0)
    ap.add_argument(
        "--storage",
        choices=["auto", "sparse", "dense"],
        default="auto",
        help="how P is held: sparse above S = 2000 (auto, as benchmarks/solvers.py), or always",
    )
    ap.add_argument(
        "--default-only",
        action="store_true",
        help="time only the default call (backend='auto'), e.g. the S = 10000, A = 10 check",
    )
    args = ap.parse_args()
    if args.default_only:
        for S in args.sizes:
            for A in args.actions:
                for problem in args.problems:
                    t, j = measure(S, A, problem, "auto", args.timeout)
                    shown = f"{t:.2f} s" if t is not None else ">timeout"
                    print(f"S = {S}, A = {A}, {problem}, default backend: {shown}, J_r = {j}")
        return
    sparse = {"auto": None, "sparse": True, "dense": False}[args.storage]
    print(f"P held: {args.storage}")
    print(
        "|     S |  A | S*A    | problem           | lp s     | decomposition s | lp / dec "
        "| J_r (lp) | J_r (dec) |"
    )
    print(
        "|------:|---:|-------:|-------------------|---------:|----------------:|---------:|---------:|----------:|"
    )
    for S in args.sizes:
        for A in args.actions:
            for problem in args.problems:
                t_lp, j_lp = measure(S, A, problem, "lp", args.timeout, sparse)
                t_dec, j_dec = measure(S, A, problem, "decomposition", args.timeout, sparse)
                fmt = lambda t: f"{t:.2f}" if t is not None else ">timeout"  # noqa: E731
                ratio = f"{t_lp / t_dec:.2f}" if t_lp and t_dec else "-"
                jl = f"{j_lp:.8g}" if j_lp is not None else "-"
                jd = f"{j_dec:.8g}" if j_dec is not None else "-"
                print(
                    f"| {S:5d} | {A:2d} | {S * A:6d} | {problem:17s} | {fmt(t_lp):>8s} | "
                    f"{fmt(t_dec):>15s} | {ratio:>8s} | {jl} | {jd} |",
                    flush=True,
                )


if __name__ == "__main__":
    main()
