"""The occupancy LP decomposed over deterministic policies (column generation), for large models.

The CMDP LP of :mod:`lexi_tabular.solvers` has the same optimum as its Dantzig-Wolfe master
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

**Lexicographic stages** (:func:`solve_lexicographic_decomposition`, Definition 3,
``definition_3``). One :class:`ColumnPool` serves every stage, so the columns found at one
stage seed the next. Stage ``j`` minimises ``J_c[order[j]]`` over the mixtures meeting the
earlier stages' constraints. A stage held at its optimum (relaxed, ``slack = 0``) adds the
row ``sum_k w_k J_c_j(pi_k) <= optimum_j + HOLD_RTOL * c_max / (1 - gamma)`` to every
later master. Since the master ranges over *all* mixtures of deterministic policies (the
whole occupancy polytope), this row is exactly the optimal face of that stage, up to the
stated tolerance (``HOLD_RTOL = 1e-12``), which only absorbs rounding so that the earlier
stage's optimal mixture stays feasible; the master's HiGHS feasibility tolerance (1e-10,
absolute, in J units) applies on top. A hold moves later optima by about ``lambda * hold``
for the held row's multiplier ``lambda``: with 1e-9 instead of 1e-12 the final J_r moved
by 2e-7 on a 30-state model; with 1e-12 the two backends agree to ~2e-10 (the LP backend
holds a stage by fixing its exact optimal face, tests/test_solvers.py). The row is not a
column filter: a point of the face may mix columns on either side of the optimum.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.optimize import linprog

from .cmdp import TabularCMDP
from .errors import InfeasibleError, SolverError
from .evaluation import evaluate, occupancy, policy_iteration

__all__ = [
    "ColumnPool",
    "solve_cmdp_decomposition",
    "solve_lexicographic_decomposition",
    "HOLD_RTOL",
]

#: A lexicographic stage held at its optimum is held at ``optimum + HOLD_RTOL * c_max/(1-gamma)``.
HOLD_RTOL = 1e-12
#: HiGHS tolerances of the restricted master LP.
_MASTER_TOL = 1e-10


class ColumnPool:
    """The deterministic policies found so far for one model and support, with their occupancies.

    Reused across solves (thresholds, objectives, lexicographic stages): every column is a
    vertex of the same occupancy polytope whatever the objective, so it stays valid.

    Args:
        cmdp: the model.
        restrict: ``None`` or a :class:`lexi_tabular.solvers.Support` (restricted actions).
        tol: pricing tolerance, relative to ``max|pricing signal| / (1 - gamma)``.
        max_rounds: pricing rounds per solve before ``SolverError``.
    """

    def __init__(
        self,
        cmdp: TabularCMDP,
        restrict: Any = None,
        *,
        tol: float = 1e-10,
        max_rounds: int = 500,
    ):
        from .solvers import KLBall, Support, _check_support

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
            _check_support(cmdp, mask)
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
        cmdp = self.cmdp
        if isinstance(maximize, str):
            if maximize != "reward":
                raise ValueError(
                    f"maximize: expected 'reward', a cost index or an array, got {maximize!r}"
                )
            return np.asarray(cmdp.r), 1.0, "J_r", "r"
        if isinstance(maximize, (int, np.integer)):
            j = int(maximize)
            if not 0 <= j < cmdp.K:
                raise ValueError(f"maximize: cost index {j} out of range for K = {cmdp.K}")
            return -np.asarray(cmdp.c[j]), -1.0, f"J_c[{j}]", ("c", j)
        arr = np.asarray(maximize, dtype=np.float64)
        if arr.shape != (cmdp.S, cmdp.A) or not np.isfinite(arr).all():
            raise ValueError(
                f"maximize: an array must be finite with shape ({cmdp.S}, {cmdp.A}), "
                f"got {arr.shape}"
            )
        return arr, 1.0, "<d, f>/(1-gamma)", None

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
        if res.status != 0:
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
        held: list[tuple[int, float]] = []
        for j, kap in rows:
            least = self.solve(j, held)["objective"]
            if least > kap + 1e-9 * max(1.0, abs(kap)):
                raise InfeasibleError(
                    f"constraint J_c[{j}] <= {kap!r} cannot be met: the least "
                    f"achievable J_c[{j}] is {least!r}",
                    constraint=f"J_c[{j}]",
                    least_value=float(least),
                )
            held.append((j, kap))

    # ------------------------------------------------------------------ results
    def solution(self, out: dict[str, Any], cost_idx: Sequence[int], t0: float):
        """The :class:`lexi_tabular.solvers.Solution` of a :meth:`solve` result."""
        from .solvers import Duals, Solution, SolverInaccurateWarning, policy_from_occupancy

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
        label, objective = out["label"], out["objective"]
        sol = Solution(
            policy=ev.policy,
            occupancy=ev.occupancy,
            J_r=ev.J_r,
            J_c=ev.J_c,
            objective=objective,
            duals=Duals(cost=lam_full, value=np.asarray(V)),
            status="optimal",
            solver="column generation",
            solve_time=time.perf_counter() - t0,
            tried=("column generation",),
        )
        if label == "J_r":
            exact = ev.J_r
        elif label.startswith("J_c["):
            exact = float(ev.J_c[int(label[4:-1])])
        else:
            exact = objective
        scale = max(cmdp.r_max, cmdp.c_max, 1e-12) / (1.0 - cmdp.gamma)
        if abs(exact - objective) > 1e-7 * max(abs(exact), 1e-3 * scale):
            warnings.warn(
                f"column generation: exact evaluation gives {label} = {exact!r}, the "
                f"master {objective!r}",
                SolverInaccurateWarning,
                stacklevel=3,
            )
        object.__setattr__(
            sol,
            "info",
            {"columns": int((out["w"] > 0).sum()), "pool": len(self.acts), "rounds": out["rounds"]},
        )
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
    Returns a :class:`lexi_tabular.solvers.Solution` with ``solver = "column generation"``;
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


def solve_lexicographic_decomposition(
    cmdp: TabularCMDP,
    order: tuple[int, ...],
    kap: np.ndarray,
    slack: float,
    restrict: Any,
    on_infeasible: str,
    *,
    tol: float = 1e-10,
    max_rounds: int = 500,
):
    """``solve_lexicographic(..., backend="decomposition")`` (arguments validated there).

    Stage thresholds: ``kappa_j`` for a feasible stage; for a relaxed one
    ``optimum + slack`` if ``slack > 0``, else ``optimum + HOLD_RTOL * c_max / (1-gamma)``
    (the stage held on its optimal face; module doc). ``StageResult.threshold`` reports
    the row actually used.
    """
    from .solvers import LexicographicResult, StageResult, _stage_status

    pool = ColumnPool(cmdp, restrict, tol=tol, max_rounds=max_rounds)
    hold = HOLD_RTOL * max(cmdp.c_max, 1e-12) / (1.0 - cmdp.gamma)
    rows: list[tuple[int, float]] = []
    pending: list[dict[str, Any]] = []
    for pos, j in enumerate(order):
        t0 = time.perf_counter()
        out = pool.solve(j, rows)
        sol = pool.solution(out, [i for i, _ in rows], t0)
        optimum = float(out["objective"])
        kj = float(kap[j])
        relaxed, name = _stage_status(cmdp, pos, j, optimum, kj, on_infeasible)
        mult = -np.asarray(out["lam"], dtype=np.float64)
        held = relaxed and slack == 0
        if not relaxed:
            threshold = kj
        else:
            threshold = optimum + (slack if slack > 0 else hold)
        if np.isfinite(threshold):
            rows.append((j, threshold))
        pending.append(
            dict(
                cost=j,
                kappa=kj,
                optimum=optimum,
                threshold=float(threshold),
                relaxed=bool(relaxed),
                held_on_face=bool(held),
                multipliers=mult,
                solution=sol,
            )
        )
    t0 = time.perf_counter()
    out = pool.solve("reward", rows)
    final = pool.solution(out, [i for i, _ in rows], t0)
    info = dict(final.info)
    info["rounds_total"] = pool.rounds
    object.__setattr__(final, "info", info)
    tol_b = 1e-7 * max(cmdp.c_max, 1e-12) / (1 - cmdp.gamma)
    stages = []
    for p in pending:
        j = p["cost"]
        binding = bool(
            abs(final.J_c[j] - p["threshold"]) <= tol_b
            or final.duals.cost[j] > 1e-9
            or p["held_on_face"]
        )
        stages.append(StageResult(binding=binding, **p))
    return LexicographicResult(order=order, stages=tuple(stages), solution=final)
