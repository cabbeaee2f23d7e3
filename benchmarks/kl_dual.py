"""The KLBall optimum by its Lagrangian dual against the Clarabel cone program:
``python benchmarks/kl_dual.py [--sizes 1000 100000] [--gammas 0.95 0.99]``.

Garnet CMDPs (A = 10, branching 5; dense ``P`` up to S = 2000, CSR above, as
benchmarks/solvers.py), behaviour policy uniform, ``eps_kl = 0.1``, one binding cost
constraint: kappa half way between the least ``J_c`` the ball allows and the ``J_c`` of the
ball's reward optimum (both by the dual, before the timed solves). For each S and gamma:

* ``dual (cold)``: the first ``solve_cmdp(..., restrict=KLBall(...))`` on the model (it
  builds the model's CSR transitions, which later solves reuse), then ``dual`` the median
  of ``--repeats`` further solves; both include the exact evaluation of the answer;
* ``clarabel``: ``solve_cmdp(..., solver="CLARABEL")``, the exponential-cone program
  (S <= ``--clarabel-max``), with the differences in J_r, eta and lambda.

Run with ``OMP_NUM_THREADS=1`` (set here unless given): the figures in
benchmarks/README.md are single-threaded, on a shared 2-core machine.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
import warnings

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402


def model(S: int, gamma: float, seed: int = 0):
    from lexi_tabular.generators import garnet
    from lexi_tabular.solvers import KLBall, solve_cmdp

    m = garnet(S, 10, 5, K=1, gamma=gamma, rng=seed, sparse=S > 2000)
    ball = KLBall(np.full((S, 10), 0.1), 0.1)
    free = solve_cmdp(m, constraints=[np.inf], restrict=ball)
    lo = solve_cmdp(m, maximize=0, constraints=[np.inf], restrict=ball).objective
    return m, ball, lo + 0.5 * (free.J_c[0] - lo)


def main() -> None:
    from lexi_tabular.generators import garnet
    from lexi_tabular.solvers import solve_cmdp

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 100000])
    ap.add_argument("--gammas", type=float, nargs="+", default=[0.95, 0.99])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--clarabel-max", type=int, default=1000)
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    print(f"OMP_NUM_THREADS={os.environ['OMP_NUM_THREADS']}")
    print("|      S | gamma | solver      |   seconds | J_r            | eta        | lambda     |")
    for S in args.sizes:
        for gamma in args.gammas:
            m, ball, kap = model(S, gamma)
            # a fresh model object (same arrays): the first solve builds its transitions
            m = garnet(S, 10, 5, K=1, gamma=gamma, rng=0, sparse=S > 2000)
            t0 = time.perf_counter()
            cold = solve_cmdp(m, constraints=[kap], restrict=ball)
            t_cold = time.perf_counter() - t0
            times = []
            for _ in range(args.repeats if S <= 10000 else 1):
                t0 = time.perf_counter()
                dual = solve_cmdp(m, constraints=[kap], restrict=ball)
                times.append(time.perf_counter() - t0)
            info = dual.info
            extra = (
                f"gap {info['gap']:.1e}, {info['newton']} Newton, "
                f"{info['soft_policy_iterations']} soft PI, {dual.status}"
            )
            for name, t, sol in (
                ("dual (cold)", t_cold, cold),
                ("dual", statistics.median(times), dual),
            ):
                print(
                    f"| {S:6d} | {gamma:5.2f} | {name:11s} | {t:9.3f} | {sol.J_r:.12f} | "
                    f"{sol.duals.kl:10.6f} | {sol.duals.cost[0]:10.6f} | {extra}",
                    flush=True,
                )
            if S <= args.clarabel_max:
                t0 = time.perf_counter()
                cone = solve_cmdp(m, constraints=[kap], restrict=ball, solver="CLARABEL")
                t = time.perf_counter() - t0
                rel_eta = dual.duals.kl / cone.duals.kl - 1
                rel_lam = dual.duals.cost[0] / cone.duals.cost[0] - 1
                diff = (
                    f"dJ_r {dual.J_r - cone.J_r:+.1e}, deta/eta {rel_eta:+.1e}, "
                    f"dlambda/lambda {rel_lam:+.1e}, {cone.status}"
                )
                print(
                    f"| {S:6d} | {gamma:5.2f} | {'clarabel':11s} | {t:9.3f} | {cone.J_r:.12f} | "
                    f"{cone.duals.kl:10.6f} | {cone.duals.cost[0]:10.6f} | {diff}",
                    flush=True,
                )


if __name__ == "__main__":
    main()
