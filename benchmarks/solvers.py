"""Speed of the exact solvers: ``python benchmarks/solvers.py [--sizes 100 1000]``.

Garnet CMDPs (A = 10, branching 5, gamma = 0.95) with one binding constraint (kappa half
way between the least achievable cost and the reward-greedy policy's cost). For each S:

* ``solve_cmdp`` (default: HiGHS IPM, presolve off, via scipy, plus policy recovery and
  exact evaluation), ``solve_cmdp(solver="CLARABEL")`` (cvxpy + Clarabel, tol 1e-10);
* raw ``scipy.optimize.linprog`` on the same matrices: HiGHS IPM without presolve, HiGHS
  default (``"highs"``), dual simplex;
* the KL-ball program (eps = 0.1, pi_b uniform): Clarabel's own API on matrices built
  here (the default), and Clarabel through cvxpy (the fallback);
* a K = 3 lexicographic solve (``on_infeasible="relax"``), through the LP and through the
  decomposition backend;
* the decomposition backend (column generation), K = 1;
* a sweep of 100 thresholds (kappa from the least achievable cost to the greedy policy's),
  fresh ``solve_cmdp`` calls against one reused ``OccupancyProgram`` (``S <= --sweep-max``).

``--large`` adds S = 100000 for the decomposition rows (minutes; the default run stays short).

Each cell runs in a fresh forked process (its peak RSS is reported) ``--repeats`` times;
the table shows medians and the ratio to the best raw HiGHS configuration of the same run.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import resource
import statistics
import time
import warnings

import numpy as np

os.environ.setdefault("OMP_NUM_THREADS", "1")


def _model(S: int, K: int, seed: int = 0):
    from lexi_tabular.evaluation import evaluate, value_iteration
    from lexi_tabular.generators import garnet
    from lexi_tabular.solvers import solve_cmdp

    m = garnet(S, 10, 5, K=K, gamma=0.95, rng=seed, sparse=S > 2000)
    _, pi_g = value_iteration(m, tol=1e-8)
    greedy = evaluate(m, pi_g).J_c
    if S <= 2000:
        lo = np.array(
            [solve_cmdp(m, maximize=j, constraints=np.full(K, np.inf)).objective for j in range(K)]
        )
    else:
        lo = np.array(
            [
                m.d0 @ value_iteration(m, j, maximize=False, tol=1e-8)[0].min(axis=1)
                for j in range(K)
            ]
        )
    return m.with_thresholds(lo + 0.5 * (greedy - lo))


def _run(name: str, S: int, q) -> None:
    warnings.simplefilter("ignore")
    from scipy.optimize import linprog

    from lexi_tabular.solvers import KLBall, OccupancyProgram, solve_cmdp, solve_lexicographic

    K = 3 if name.startswith("lexicographic K=3") else 1
    m = _model(S, K)
    t0 = time.perf_counter()
    extra = ""
    if name == "solve_cmdp (HiGHS)":
        sol = solve_cmdp(m)
        extra = f"J_r={sol.J_r:.10g}"
    elif name == "solve_cmdp (Clarabel direct)":
        sol = solve_cmdp(m, solver="CLARABEL")
        extra = f"J_r={sol.J_r:.10g}"
    elif name.startswith("raw linprog"):
        prog = OccupancyProgram(m)
        method, opts = {
            "raw linprog ipm nopresolve": ("highs-ipm", {"presolve": False}),
            "raw linprog highs default": ("highs", {}),
            "raw linprog dual simplex": ("highs-ds", {}),
        }[name]
        t0 = time.perf_counter()
        res = linprog(
            -prog.r / S,
            A_ub=prog.c / S,
            b_ub=m.kappa,
            A_eq=prog.M,
            b_eq=prog.b,
            bounds=(0, None),
            method=method,
            options=opts,
        )
        extra = f"J_r={-res.fun:.10g}"
    elif name.startswith("KL ball"):
        pi_b = np.full((m.S, m.A), 1.0 / m.A)
        solver = "CVXPY:CLARABEL" if "cvxpy" in name else "CLARABEL"
        t0 = time.perf_counter()
        sol = solve_cmdp(m, constraints=[np.inf], restrict=KLBall(pi_b, 0.1), solver=solver)
        extra = f"J_r={sol.J_r:.10g}"
    elif name.startswith("lexicographic K=3"):
        backend = "decomposition" if "decomp" in name else "lp"
        t0 = time.perf_counter()
        res = solve_lexicographic(m, on_infeasible="relax", backend=backend)
        extra = f"J_r={res.solution.J_r:.10g}"
        if backend == "decomposition":
            extra += f" rounds={res.solution.info['rounds_total']}"
    elif name.startswith("sweep"):
        inf = np.full(m.K, np.inf)
        lo = solve_cmdp(m, maximize=0, constraints=inf).objective
        hi = solve_cmdp(m, constraints=inf).J_c[0]
        ks = np.linspace(lo + 1e-3 * (hi - lo), hi, 100)
        t0 = time.perf_counter()
        if "fresh" in name:
            sols = [solve_cmdp(m, constraints=[k]) for k in ks]
        else:
            prog = OccupancyProgram(m)
            sols = [prog.solve([k]) for k in ks]
        dt = time.perf_counter() - t0
        extra = f"{100 / dt:.0f} solves/s, sum J_r={sum(x.J_r for x in sols):.10g}"
    elif name == "decomposition":
        t0 = time.perf_counter()
        sol = solve_cmdp(m, backend="decomposition")
        extra = f"J_r={sol.J_r:.10g} rounds={sol.info['rounds']}"
    dt = time.perf_counter() - t0
    q.put((dt, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, extra))


def cell(name: str, S: int, repeats: int, timeout: float):
    ctx = mp.get_context("fork")
    times, rss, extra = [], 0.0, ""
    for _ in range(repeats):
        q = ctx.Queue()
        p = ctx.Process(target=_run, args=(name, S, q))
        p.start()
        p.join(timeout)
        if p.is_alive():
            p.kill()
            return None, None, f"> {timeout:.0f} s"
        if q.empty():
            return None, None, "failed"
        dt, mem, extra = q.get()
        times.append(dt)
        rss = max(rss, mem)
    return statistics.median(times), rss, extra


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[100, 1000])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--timeout", type=float, default=300.0)
    ap.add_argument("--kl-max", type=int, default=1000, help="largest S for the KL program")
    ap.add_argument("--sweep-max", type=int, default=100, help="largest S for the sweeps")
    ap.add_argument("--large", action="store_true", help="add S = 100000 (decomposition rows only)")
    args = ap.parse_args()
    if args.large and 100000 not in args.sizes:
        args.sizes.append(100000)
    names = [
        "raw linprog ipm nopresolve",
        "raw linprog highs default",
        "raw linprog dual simplex",
        "solve_cmdp (HiGHS)",
        "solve_cmdp (Clarabel direct)",
        "KL ball (Clarabel direct)",
        "KL ball (cvxpy+Clarabel)",
        "lexicographic K=3",
        "lexicographic K=3 decomp.",
        "decomposition",
        "sweep 100 kappa, fresh",
        "sweep 100 kappa, program",
    ]
    print(
        f"{'S':>6} | {'configuration':<28} | {'median s':>9} | {'x best raw':>10} | "
        f"{'peak RSS MB':>11} | check"
    )
    for S in args.sizes:
        active = [
            n
            for n in names
            if not (n.startswith("KL") and S > args.kl_max)
            and not (n.startswith("sweep") and S > args.sweep_max)
            and not (S > 5000 and "decomp" not in n)
        ]
        # Interleave the repeats (every configuration once per round), so that load from
        # other processes on this shared machine biases no configuration in particular.
        runs: dict[str, list] = {n: [] for n in active}
        for _ in range(args.repeats):
            for name in active:
                if runs[name] and runs[name][-1][0] is None:
                    continue
                runs[name].append(cell(name, S, 1, args.timeout))
        best_raw = min(
            (
                statistics.median(r[0] for r in runs[n])
                for n in active
                if n.startswith("raw") and runs[n][-1][0] is not None
            ),
            default=None,
        )
        for name in active:
            if runs[name][-1][0] is None:
                print(f"{S:>6} | {name:<28} | {runs[name][-1][2]:>9} |")
                continue
            t = statistics.median(r[0] for r in runs[name])
            mem = max(r[1] for r in runs[name])
            extra = runs[name][-1][2]
            ratio = f"{t / best_raw:10.2f}" if best_raw else f"{'-':>10}"
            print(f"{S:>6} | {name:<28} | {t:9.3f} | {ratio} | {mem:11.0f} | {extra}", flush=True)


if __name__ == "__main__":
    main()
