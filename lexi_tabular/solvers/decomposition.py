"""The occupancy LP decomposed over deterministic policies (column generation), for large models.

The CMDP LP of :mod:`.program` has the same optimum as its Dantzig-Wolfe master
over the vertices of the flow polytope, the occupancies of deterministic policies::

    max_{w in simplex}  sum_k w_k J_f(pi_k)   s.t.  sum_k w_k J_c_j(pi_k) <= kappa_j.

Only the columns found so far are kept (a restricted master LP with a handful of
columns, solved by HiGHS). A new column is priced by exact policy iteration on the
Lagrangian signal ``f - sum_j lambda_j c_j`` with the master's duals ``lambda``; it enters
when its Lagrangian return exceeds the master's convexity dual ``mu``. When none does,
the restricted master is optimal for the full LP (LP duality), and the optimum mixes at
most K + 1 deterministic policies. A column is stored as its actions and its exact state
occupancy ``d_s`` (one Krylov solve of ``(I - gamma P_pi)^T d_s = (1 - gamma) d0`` on
sparse models; direct sparse factorisations fill in on random transition graphs), so the
return of any signal ``nu`` is ``sum_s d_s(s) nu(s, pi(s)) / (1 - gamma)``. The stationary
policy is recovered from the mixed occupancy ``sum_k w_k d^{pi_k}`` and evaluated exactly.

Infeasible constraints are found by a phase 1 (minimise the total slack over the same
columns); a support restriction becomes a restricted action set in policy iteration.

Lexicographic stages run through :mod:`.lexicographic`, which holds a relaxed stage by a
master row (:data:`~.base.HOLD_RTOL`); one :class:`ColumnPool` serves every stage.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.optimize import linprog

from ..cmdp import TabularCMDP
from ..errors import InfeasibleError, SolverError
from ..evaluation import evaluate, occupancy, policy_iteration
from . import statuses
from .base import (
    Duals,
    KLBall,
    Solution,
    Support,
    check_exact,
    check_support,
    diagnose_infeasible,
    objective_signal,
    policy_from_occupancy,
)

__all__ = ["ColumnPool", "solve_cmdp_decomposition"]

#: HiGHS tolerances of the restricted master LP.
_MASTER_TOL = 1e-10


class ColumnPool:
    """The deterministic policies found so far for one model and support, with their occupancies.

    Reused across solves (thresholds, objectives, lexicographic stages): every column is a
    vertex of the same occupancy polytope whatever the objective, so it stays valid.

    Args:
        cmdp: the model.
        restrict: ``None`` or a :class:`~.base.Support` (restricted actions).
        tol: pricing tolerance, relative to ``max|pricing signal| / (1 - gamma)``.
        max_rounds: pricing rounds per solve before ``SolverError``.
    """

    #: The ``backend`` of ``solve_cmdp`` that uses this pool.
    backend = "decomposition"

    def __init__(
        self,
        cmdp: TabularCMDP,
        restrict: Any = None,
        *,
        tol: float = 1e-10,
        max_rounds: int = 500,
    ):
        if isinstance(restrict, KLBall):
            raise ValueError(
                "backend='decomposition' handles Support restrictions only; the KL "
                "ball is not a linear restriction (use backend='lp')"
            )
        if restrict is not None and not isinstance(restrict, Support):
            raise TypeError(f"restrict: expected Support or None, got {type(restrict)}")
        self.cmdp = cmdp
        self.restrict = restrict
        self.tol = float(tol)
        self.max_rounds = int(max_rounds)
        mask = None if restrict is None else restrict.allowed(cmdp)
        self.pi_b = None if restrict is None else restrict.behaviour(cmdp)
        if mask is not None:
            check_support(cmdp, mask)
            mask = mask | ~mask.any(axis=1, keepdims=True)  # unreachable empty rows: any action
        self.mask = mask
        self.acts: list[np.ndarray] = []  # (S,) int32 per column
        self.ds: list[np.ndarray] = []  # (S,) state occupancy per column
        self._keys: set[bytes] = set()
        self._J_cache: dict[Any, np.ndarray] = {}  # signal key -> returns of the columns
        self._seeded: set[Any] = set()
        self.rounds = 0

    # ------------------------------------------------------------------ columns
    def add(self, pi: np.ndarray) -> bool:
        """Add the deterministic policy ``pi (S, A)`` as a column; False if already there."""
        a = np.argmax(pi, axis=1).astype(np.int32)
        key = a.tobytes()
        if key in self._keys:
            return False
        d = occupancy(self.cmdp, pi)
        self.acts.append(a)
        self.ds.append(d.sum(axis=1))
        self._keys.add(key)
        return True

    def returns(self, nu: np.ndarray, key: Any = None) -> np.ndarray:
        """``J_nu`` of every column, ``(n,)``: ``sum_s d_s(s) nu(s, pi_k(s)) / (1 - gamma)``.

        With a ``key``, the values are cached and only new columns are computed.
        """
        S, n = self.cmdp.S, len(self.acts)
        done = self._J_cache.get(key, np.zeros(0)) if key is not None else np.zeros(0)
        rng = np.arange(S)
        new = [
            float(self.ds[k] @ nu[rng, self.acts[k]]) / (1.0 - self.cmdp.gamma)
            for k in range(done.size, n)
        ]
        out = np.concatenate([done, np.array(new, dtype=np.float64)])
        if key is not None:
            self._J_cache[key] = out
        return out

    def _signal(self, maximize: Any) -> tuple[np.ndarray, float, str, Any]:
        obj = objective_signal(self.cmdp, maximize)
        return obj.f, obj.sign, obj.label, obj.key

    def _cost_returns(self, j: int) -> np.ndarray:
        return self.returns(np.asarray(self.cmdp.c[j]), ("c+", j))

    def _seed(self, key: Any, f: np.ndarray) -> None:
        if key is not None and key in self._seeded:
            return
        pi, _ = policy_iteration(self.cmdp, f, mask=self.mask)
        self.add(pi)
        if key is not None:
            self._seeded.add(key)

    # ------------------------------------------------------------------ the master
    def _master(self, g: np.ndarray, C: np.ndarray, b: np.ndarray, phase1: bool):
        """Restricted master: max ``g @ w`` s.t. ``C w <= b``, ``w`` in the simplex (or phase 1)."""
        n, m = g.size, b.size
        if phase1:
            c = np.concatenate([np.zeros(n), np.ones(m)])
            A_ub = np.hstack([C, -np.eye(m)])
            A_eq = np.concatenate([np.ones(n), np.zeros(m)])[None]
        else:
            c = -g
            A_ub = C if m else None
            A_eq = np.ones((1, n))
        res = linprog(
            c,
            A_ub=A_ub,
            b_ub=b if m else None,
            A_eq=A_eq,
            b_eq=[1.0],
            bounds=(0, None),
            method="highs",
            options={
                "primal_feasibility_tolerance": _MASTER_TOL,
                "dual_feasibility_tolerance": _MASTER_TOL,
            },
        )
        if statuses.outcome(statuses.LINPROG, res.status) != statuses.OPTIMAL:
            raise SolverError(
                f"column generation: master LP status {res.status} ({res.message})",
                solver="HIGHS",
                status=str(res.status),
                tried=("HIGHS",),
            )
        lam = np.clip(-np.asarray(res.ineqlin.marginals), 0.0, None) if m else np.zeros(0)
        # The convexity dual, recomputed from the columns themselves (the master's own mu
        # carries HiGHS's ~1e-7 dual tolerance, enough to re-price an existing column):
        # mu = max_k Lagrangian return of column k (equal on the columns in the basis).
        gg = np.zeros(n) if phase1 else g
        mu = float(np.max(gg - C.T @ lam)) if m else float(np.max(gg))
        return res, lam, mu

    def solve(
        self,
        maximize: Any = "reward",
        rows: Sequence[tuple[int, float]] = (),
    ) -> dict[str, Any]:
        """Column generation for ``max J_f`` s.t. ``J_c_j <= b`` for each ``(j, b)`` in ``rows``.

        Returns a dict: ``w`` (weights of the columns), ``lam`` ``(len(rows),)``
        multipliers, ``objective`` (J units, the stated sign), ``V`` (the flow duals: the
        value of the last priced Lagrangian signal), ``rounds``, ``sign``, ``label``.
        Raises ``InfeasibleError`` (naming the first row, in the given order, that cannot
        be met given the earlier ones) or ``SolverError``.
        """
        cmdp = self.cmdp
        f, sign, label, key = self._signal(maximize)
        rows = [(int(j), float(b)) for j, b in rows]
        idx = [j for j, _ in rows]
        b = np.array([bb for _, bb in rows], dtype=np.float64)
        self._seed(key if key is not None else None, f)
        for j in idx:
            self._seed(("c", j), -np.asarray(cmdp.c[j]))
        c_idx = np.asarray(cmdp.c)[idx] if idx else np.zeros((0, cmdp.S, cmdp.A))
        base = max(float(np.abs(f).max()), cmdp.c_max, 1e-12) / (1.0 - cmdp.gamma)
        rounds = 0
        pi_prev = None
        V_price = None
        for phase1 in (True, False):
            if phase1 and not idx:
                continue
            while True:
                rounds += 1
                if rounds > self.max_rounds:
                    raise SolverError(
                        f"column generation: no convergence in {self.max_rounds} rounds",
                        solver="column generation",
                        status="iteration_limit",
                        tried=("column generation",),
                    )
                g = self.returns(f, key)
                C = np.array([self._cost_returns(j) for j in idx]) if idx else np.zeros((0, g.size))
                res, lam, mu = self._master(g, C, b, phase1)
                if phase1 and res.fun <= self.tol * base:
                    break
                nu = (0.0 if phase1 else 1.0) * f - np.einsum("k,ksa->sa", lam, c_idx)
                scale = max(float(np.abs(nu).max()), 1e-12) / (1.0 - cmdp.gamma)
                if pi_prev is None:  # start from the pool's best column for this signal
                    k = int(np.argmax((np.zeros(g.size) if phase1 else g) - C.T @ lam))
                    pi_prev = np.zeros((cmdp.S, cmdp.A))
                    pi_prev[np.arange(cmdp.S), self.acts[k]] = 1.0
                pi_new, V = policy_iteration(cmdp, nu, mask=self.mask, pi0=pi_prev)
                V_price = V
                gain = float(cmdp.d0 @ V) - mu
                if gain <= self.tol * max(scale, base * (not phase1)) or not self.add(pi_new):
                    break
                pi_prev = pi_new
            if phase1 and res.fun > self.tol * base:
                self._diagnose(rows)
                raise InfeasibleError(
                    "the constraints cannot be met jointly",
                    constraint="joint",
                    least_value=float(res.fun),
                )
        self.rounds += rounds
        n = len(self.acts)
        return dict(
            w=np.clip(res.x[:n], 0.0, None),
            lam=lam,
            objective=sign * float(-res.fun),
            V=V_price,
            rounds=rounds,
            sign=sign,
            label=label,
        )

    def _diagnose(self, rows: list[tuple[int, float]]) -> None:
        cons = dict(rows)

        def least_given(j: int, held: list[int]) -> float:
            return self.solve(j, [(i, cons[i]) for i in held])["objective"]

        diagnose_infeasible(least_given, cons)

    # ------------------------------------------------------------------ results
    def solution(self, out: dict[str, Any], cost_idx: Sequence[int], t0: float) -> Solution:
        """The :class:`~.base.Solution` of a :meth:`solve` result."""
        cmdp = self.cmdp
        S, A, K = cmdp.S, cmdp.A, cmdp.K
        d = np.zeros((S, A))
        for wk, a, ds in zip(out["w"], self.acts, self.ds, strict=True):
            if wk > 0:
                d[np.arange(S), a] += wk * ds
        pi = policy_from_occupancy(d, self.mask, self.pi_b)
        ev = evaluate(cmdp, pi)
        lam_full = np.zeros(K)
        for j, lam in zip(cost_idx, out["lam"], strict=True):
            lam_full[j] = max(lam_full[j], lam)
        V = out["V"] if out["V"] is not None else np.full(S, np.nan)
        sol = Solution(
            policy=ev.policy,
            occupancy=ev.occupancy,
            J_r=ev.J_r,
            J_c=ev.J_c,
            objective=out["objective"],
            duals=Duals(cost=lam_full, value=np.asarray(V)),
            status="optimal",
            solver="column generation",
            solve_time=time.perf_counter() - t0,
            tried=("column generation",),
            info={
                "columns": int((out["w"] > 0).sum()),
                "pool": len(self.acts),
                "rounds": out["rounds"],
            },
        )
        scale = max(cmdp.r_max, cmdp.c_max, 1e-12) / (1.0 - cmdp.gamma)
        check_exact(sol, out["label"], 1e-3 * scale)
        return sol


def solve_cmdp_decomposition(
    cmdp: TabularCMDP,
    *,
    maximize: Any = "reward",
    constraints: dict[int, float] | None = None,
    restrict: Any = None,
    tol: float = 1e-10,
    max_rounds: int = 500,
    pool: ColumnPool | None = None,
):
    """Column generation for ``solve_cmdp(..., backend="decomposition")``.

    Args:
        constraints: ``{cost index: kappa}`` (finite thresholds only).
        restrict: ``None`` or a ``Support`` (a ``KLBall`` is not linear: ``ValueError``).
        tol: pricing tolerance, relative to ``max|signal| / (1 - gamma)``.
        pool: a :class:`ColumnPool` of ``cmdp`` to reuse (sweeps); its restriction wins.
    Returns a :class:`~.base.Solution` with ``solver = "column generation"``;
    ``sol.info`` holds the number of columns in the optimal mixture, the pool size and the
    pricing rounds.
    """
    if pool is None:
        pool = ColumnPool(cmdp, restrict, tol=tol, max_rounds=max_rounds)
    elif not isinstance(pool, ColumnPool):
        raise TypeError(f"program: expected a ColumnPool for this backend, got {type(pool)}")
    elif pool.cmdp is not cmdp:
        raise ValueError("pool: built for another model")
    t0 = time.perf_counter()
    cons = dict(constraints or {})
    rows = sorted(cons.items())
    out = pool.solve(maximize, rows)
    return pool.solution(out, [j for j, _ in rows], t0)
