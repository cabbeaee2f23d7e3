"""The occupancy LP decomposed over deterministic policies (column generation), for large models.

The CMDP LP of :mod:`lexi_tabular.solvers` has the same optimum as its Dantzig-Wolfe master
over the vertices of the flow polytope, the occupancies of deterministic policies::

    max_{w in simplex}  sum_k w_k J_f(pi_k)   s.t.  sum_k w_k J_c_j(pi_k) <= kappa_j.

Only the columns found so far are kept (a restricted master LP with a handful of
columns, solved by HiGHS). A new column is priced by exact policy iteration on the
Lagrangian signal ``f - sum_j lambda_j c_j`` with the master's duals ``lambda``; it enters
when its Lagrangian return exceeds the master's convexity dual ``mu``. When none does,
the restricted master is optimal for the full LP (LP duality), and the optimum mixes at
most K + 1 deterministic policies. Exact evaluation of each column uses the Krylov
solves of :mod:`lexi_tabular.evaluation` on sparse models (direct sparse factorisations
fill in on random transition graphs). The stationary policy is recovered from the mixed
occupancy ``sum_k w_k d^{pi_k}``, and evaluated exactly again.

Infeasible constraints are found by a phase 1 (minimise the total slack over the same
columns); a support restriction becomes a restricted action set in policy iteration.
"""

from __future__ import annotations

import time
import warnings
from typing import Any

import numpy as np
from scipy.optimize import linprog

from .cmdp import TabularCMDP
from .errors import InfeasibleError, SolverError
from .evaluation import evaluate, policy_iteration

__all__ = ["solve_cmdp_decomposition"]


def _signal(cmdp: TabularCMDP, maximize: Any) -> tuple[np.ndarray, float, str]:
    if isinstance(maximize, str):
        if maximize != "reward":
            raise ValueError(
                f"maximize: expected 'reward', a cost index or an array, got {maximize!r}"
            )
        return np.asarray(cmdp.r), 1.0, "J_r"
    if isinstance(maximize, (int, np.integer)):
        j = int(maximize)
        if not 0 <= j < cmdp.K:
            raise ValueError(f"maximize: cost index {j} out of range for K = {cmdp.K}")
        return -np.asarray(cmdp.c[j]), -1.0, f"J_c[{j}]"
    arr = np.asarray(maximize, dtype=np.float64)
    if arr.shape != (cmdp.S, cmdp.A):
        raise ValueError(f"maximize: expected shape ({cmdp.S}, {cmdp.A}), got {arr.shape}")
    return arr, 1.0, "<d, f>/(1-gamma)"


def solve_cmdp_decomposition(
    cmdp: TabularCMDP,
    *,
    maximize: Any = "reward",
    constraints: dict[int, float] | None = None,
    restrict: Any = None,
    tol: float = 1e-10,
    max_rounds: int = 500,
):
    """Column generation for ``solve_cmdp(..., backend="decomposition")``.

    Args:
        constraints: ``{cost index: kappa}`` (finite thresholds only).
        restrict: ``None`` or a ``Support`` (a ``KLBall`` is not linear: ``ValueError``).
        tol: pricing tolerance, relative to ``max|signal| / (1 - gamma)``.
    Returns a :class:`lexi_tabular.solvers.Solution` with ``solver = "column generation"``.
    """
    from .solvers import Duals, KLBall, Solution, Support, _check_support, policy_from_occupancy

    if isinstance(restrict, KLBall):
        raise ValueError(
            "backend='decomposition' handles Support restrictions only; the KL "
            "ball is not a linear restriction (use backend='lp')"
        )
    if restrict is not None and not isinstance(restrict, Support):
        raise TypeError(f"restrict: expected Support or None, got {type(restrict)}")
    cons = dict(constraints or {})
    idx = sorted(cons)
    kappa = np.array([cons[j] for j in idx], dtype=np.float64)
    S, A, K = cmdp.S, cmdp.A, cmdp.K
    mask = None if restrict is None else restrict.allowed(cmdp)
    pi_b = None if restrict is None else restrict.behaviour(cmdp)
    if mask is not None:
        _check_support(cmdp, mask)
        mask = mask | ~mask.any(axis=1, keepdims=True)  # unreachable empty rows: any action
    f, sign, label = _signal(cmdp, maximize)
    scale = max(float(np.abs(f).max()), cmdp.c_max, 1e-12) / (1.0 - cmdp.gamma)
    t0 = time.perf_counter()

    cols_J: list[np.ndarray] = []  # [J_f, J_c[idx]...]
    cols_act: list[np.ndarray] = []
    cols_ds: list[np.ndarray] = []

    def add(pi: np.ndarray) -> None:
        ev = evaluate(cmdp, pi)
        J_f = float(np.einsum("sa,sa->", ev.occupancy, f)) / (1.0 - cmdp.gamma)
        cols_J.append(np.concatenate([[J_f], ev.J_c[idx]]))
        cols_act.append(np.argmax(pi, axis=1))
        cols_ds.append(ev.state_occupancy)

    pi_f, _ = policy_iteration(cmdp, f, mask=mask)
    add(pi_f)
    for j in idx:
        pi_j, _ = policy_iteration(cmdp, -np.asarray(cmdp.c[j]), mask=mask)
        add(pi_j)

    def master(phase1: bool):
        Jm = np.array(cols_J)  # (n, 1 + m)
        n, m = Jm.shape[0], len(idx)
        if phase1:
            c = np.concatenate([np.zeros(n), np.ones(m)])
            A_ub = np.hstack([Jm[:, 1:].T, -np.eye(m)]) if m else None
            A_eq = np.concatenate([np.ones(n), np.zeros(m)])[None]
        else:
            c = -Jm[:, 0]
            A_ub = Jm[:, 1:].T if m else None
            A_eq = np.ones((1, n))
        res = linprog(
            c,
            A_ub=A_ub,
            b_ub=kappa if m else None,
            A_eq=A_eq,
            b_eq=[1.0],
            bounds=(0, None),
            method="highs",
            options={"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10},
        )
        if res.status != 0:
            raise SolverError(
                f"column generation: master LP status {res.status} ({res.message})",
                solver="HIGHS",
                status=str(res.status),
                tried=("HIGHS",),
            )
        lam = -np.asarray(res.ineqlin.marginals) if m else np.zeros(0)
        lam = np.clip(lam, 0.0, None)
        # The convexity dual, recomputed from the columns themselves (the master's own mu
        # carries HiGHS's ~1e-7 dual tolerance, enough to re-price an existing column):
        # mu = max_k Lagrangian return of column k (equal on the columns in the basis).
        g = np.zeros(n) if phase1 else Jm[:, 0]
        mu = float(np.max(g - Jm[:, 1:] @ lam)) if m else float(np.max(g))
        return res, lam, mu

    rounds = 0
    pi_prev = pi_f
    V_price = None
    for phase1 in (True, False):
        while True:
            rounds += 1
            if rounds > max_rounds:
                raise SolverError(
                    f"column generation: no convergence in {max_rounds} rounds",
                    solver="column generation",
                    status="iteration_limit",
                    tried=("column generation",),
                )
            res, lam, mu = master(phase1)
            if phase1 and res.fun <= tol * scale:
                break
            nu = (0.0 if phase1 else 1.0) * f - np.einsum("k,ksa->sa", lam, cmdp.c[idx])
            pi_new, V = policy_iteration(cmdp, nu, mask=mask, pi0=pi_prev)
            V_price = V
            gain = float(cmdp.d0 @ V) - mu
            a_new = np.argmax(pi_new, axis=1)
            if gain <= tol * scale or any(np.array_equal(a_new, a) for a in cols_act):
                break
            pi_prev = pi_new
            add(pi_new)
        if phase1 and res.fun > tol * scale:
            # Infeasible: name the first constraint that fails given the earlier ones.
            held: dict[int, float] = {}
            for j in idx:
                least = solve_cmdp_decomposition(
                    cmdp, maximize=j, constraints=held, restrict=restrict, tol=tol
                ).objective
                if least > cons[j] + 1e-9 * max(1.0, abs(cons[j])):
                    raise InfeasibleError(
                        f"constraint J_c[{j}] <= {cons[j]!r} cannot be met: the least "
                        f"achievable J_c[{j}] is {least!r}",
                        constraint=f"J_c[{j}]",
                        least_value=float(least),
                    )
                held[j] = cons[j]
            raise InfeasibleError(
                "the constraints cannot be met jointly",
                constraint="joint",
                least_value=float(res.fun),
            )
    w = np.clip(res.x[: len(cols_J)], 0.0, None)
    d = np.zeros((S, A))
    for wk, a, ds in zip(w, cols_act, cols_ds, strict=True):
        if wk > 0:
            d[np.arange(S), a] += wk * ds
    pi = policy_from_occupancy(d, mask, pi_b)
    ev = evaluate(cmdp, pi)
    dt = time.perf_counter() - t0
    lam_full = np.zeros(K)
    lam_full[idx] = lam
    objective = sign * float(-res.fun)
    if V_price is None:
        V_price = np.full(S, np.nan)
    sol = Solution(
        policy=ev.policy,
        occupancy=ev.occupancy,
        J_r=ev.J_r,
        J_c=ev.J_c,
        objective=objective,
        duals=Duals(cost=lam_full, value=np.asarray(V_price)),
        status="optimal",
        solver="column generation",
        solve_time=dt,
        tried=("column generation",),
    )
    exact = (
        ev.J_r
        if label == "J_r"
        else (float(ev.J_c[int(label[4:-1])]) if label.startswith("J_c[") else objective)
    )
    if abs(exact - objective) > 1e-7 * max(abs(exact), 1e-3 * scale):
        from .solvers import SolverInaccurateWarning

        warnings.warn(
            f"column generation: exact evaluation gives {label} = {exact!r}, the "
            f"master {objective!r}",
            SolverInaccurateWarning,
            stacklevel=2,
        )
    object.__setattr__(sol, "info", {"columns": len(cols_J), "rounds": rounds})
    return sol
