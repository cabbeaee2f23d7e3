"""The occupancy LP decomposed over deterministic policies (column generation), for large models.

The CMDP LP of :mod:`.program` has the same optimum as its Dantzig-Wolfe master
over the vertices of the flow polytope, the occupancies of deterministic policies::

    max_{w in simplex}  sum_k w_k J_f(pi_k)   s.t.  sum_k w_k J_c_j(pi_k) <= kappa_j.

Only the columns found so far are kept (a restricted master LP with a handful of
columns, solved by HiGHS). A new column is priced by exact policy iteration on the
Lagrangian signal ``f - sum_j lambda_j c_j``; it enters when its Lagrangian return exceeds
the master's convexity dual ``mu``. When none does at the master's own duals, the
restricted master is optimal for the full LP (LP duality), and the optimum mixes at most
K + 1 deterministic policies. A column is stored as its actions and its exact state
occupancy ``d_s`` (one Krylov solve of ``(I - gamma P_pi)^T d_s = (1 - gamma) d0`` on
sparse models; direct sparse factorisations fill in on random transition graphs), so the
return of any signal ``nu`` is ``sum_s d_s(s) nu(s, pi(s)) / (1 - gamma)``. The stationary
policy is recovered from the mixed occupancy ``sum_k w_k d^{pi_k}`` and evaluated exactly.

**Dual stabilisation** (Wentges smoothing; ``smoothing`` = alpha, default 0.5). The
master's duals jump from round to round (the tail of 50-60 rounds that the last
lexicographic stage of a K = 3 model took). Every pricing at duals ``lambda`` gives the
Lagrangian bound ``L(lambda) = d0 @ V*_lambda + lambda @ b >= optimum`` (``V*`` the
optimal value of the priced signal); the duals with the least bound so far are the
*centre*, and a round prices at ``alpha * centre + (1 - alpha) * master duals``. A round
whose column does not improve the master (a mis-pricing) moves the next pricing point
towards the master's duals (``alpha_k = max(0, 1 - k (1 - alpha))`` after ``k`` of them).
When the bound gap ``min L - master value`` is within the tolerance, or after the
mis-pricings, a round prices at the master's own duals: the stopping test is that
unsmoothed round's, as without smoothing, so the answer, its multipliers and its value
function are those of the unstabilised method. ``smoothing=0`` is the unstabilised method.

**Solves** (``fast_solves=True``, the default): pricing is Howard's policy iteration on
the pool's own :class:`~.linear.Transitions` (``P_pi`` by row selection, BiCGSTAB
warm-started from the last value function; dense LU up to ``DENSE_STATES`` states) from
the previous pricing policy, and a column's occupancy is one warm-started transposed
solve. ``fast_solves=False`` prices with :func:`lexi_tabular.evaluation.policy_iteration`
and :func:`~lexi_tabular.evaluation.occupancy` (GMRES(60), cold) as before.

Progress: a solve that has run for ``LOG_AFTER_S`` seconds logs each round at INFO
(logger ``lexi_tabular.solvers``: the round, the master value, the bound and the gap);
shorter ones at DEBUG.

Infeasible constraints are found by a phase 1 (minimise the total slack over the same
columns); a support restriction becomes a restricted action set in policy iteration.

Lexicographic stages run through :mod:`.lexicographic`, which holds a relaxed stage by a
master row (:data:`~.base.HOLD_RTOL`); one :class:`ColumnPool` serves every stage.
"""

from __future__ import annotations

import logging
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
from .linear import transitions

__all__ = ["ColumnPool", "solve_cmdp_decomposition", "LOG_AFTER_S"]

#: HiGHS tolerances of the restricted master LP.
_MASTER_TOL = 1e-10
#: Rounds of a solve running longer than this (seconds) are logged at INFO.
LOG_AFTER_S = 2.0
#: A smoothing weight below this prices at the master's duals.
_MIN_SMOOTHING = 0.05
#: Policy iteration makes a switch only where it improves by more than this (relative to
#: the value scale), as :func:`lexi_tabular.evaluation.policy_iteration`.
_PI_TOL = 1e-12

log = logging.getLogger("lexi_tabular.solvers")


class ColumnPool:
    """The deterministic policies found so far for one model and support, with their occupancies.

    Reused across solves (thresholds, objectives, lexicographic stages): every column is a
    vertex of the same occupancy polytope whatever the objective, so it stays valid.

    Args:
        cmdp: the model.
        restrict: ``None`` or a :class:`~.base.Support` (restricted actions).
        tol: pricing tolerance, relative to ``max|pricing signal| / (1 - gamma)``.
        max_rounds: pricing rounds per solve before ``SolverError``.
        smoothing: the Wentges weight ``alpha`` in ``[0, 1)`` of the best-bound duals
            (module doc); 0 prices at the master's duals only.
        fast_solves: price and compute occupancies with the pool's warm-started solves
            (module doc); False uses evaluation.py's ``policy_iteration`` and ``occupancy``.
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
        smoothing: float = 0.5,
        fast_solves: bool = True,
    ):
        if isinstance(restrict, KLBall):
            raise ValueError(
                "backend='decomposition' handles Support restrictions only; the KL "
                "ball is not a linear restriction (use backend='lp')"
            )
        if restrict is not None and not isinstance(restrict, Support):
            raise TypeError(f"restrict: expected Support or None, got {type(restrict)}")
        if not 0.0 <= smoothing < 1.0:
            raise ValueError(f"smoothing = {smoothing!r}: must lie in [0, 1)")
        self.cmdp = cmdp
        self.restrict = restrict
        self.tol = float(tol)
        self.max_rounds = int(max_rounds)
        self.smoothing = float(smoothing)
        self.fast_solves = bool(fast_solves)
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
        self._trans = transitions(cmdp) if self.fast_solves else None
        self._V_warm: np.ndarray | None = None

    # ------------------------------------------------------------------ columns
    def add(self, pi: np.ndarray) -> bool:
        """Add the deterministic policy ``pi (S, A)`` as a column; False if already there."""
        return self._add(np.argmax(pi, axis=1).astype(np.int32))

    def _add(self, a: np.ndarray, system: Any = None) -> bool:
        """Add the column of actions ``a (S,)`` (``system``: its :class:`PolicySystem`)."""
        key = a.tobytes()
        if key in self._keys:
            return False
        cmdp = self.cmdp
        if self._trans is None:
            pi = np.zeros((cmdp.S, cmdp.A))
            pi[np.arange(cmdp.S), a] = 1.0
            d_s = occupancy(cmdp, pi).sum(axis=1)
        else:
            system = self._trans.system(actions=a) if system is None else system
            x0 = self.ds[-1] if self.ds else None
            d_s = system.solve((1.0 - cmdp.gamma) * cmdp.d0, transpose=True, x0=x0)
            d_s = np.clip(d_s, 0.0, None)
        self.acts.append(a)
        self.ds.append(d_s)
        self._keys.add(key)
        return True

    def _price(self, nu: np.ndarray, a0: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, Any]:
        """An optimal deterministic policy for ``nu``: ``(actions, V, system)`` (Howard's
        policy iteration from ``a0``, or from the greedy policy of ``nu``)."""
        cmdp = self.cmdp
        S = cmdp.S
        score0 = nu if self.mask is None else np.where(self.mask, nu, -np.inf)
        if self._trans is None:
            pi0 = None
            if a0 is not None:
                pi0 = np.zeros((S, cmdp.A))
                pi0[np.arange(S), a0] = 1.0
            pi, V = policy_iteration(cmdp, nu, mask=self.mask, pi0=pi0)
            return np.argmax(pi, axis=1).astype(np.int32), V, None
        a = (np.argmax(score0, axis=1) if a0 is None else a0).astype(np.int32)
        rng = np.arange(S)
        scale = (float(np.abs(nu).max()) + 1e-300) / (1.0 - cmdp.gamma)
        while True:
            system = self._trans.system(actions=a)
            V = system.solve(nu[rng, a], x0=self._V_warm)
            self._V_warm = V
            Q = self._trans.q(nu, V)
            if self.mask is not None:
                Q = np.where(self.mask, Q, -np.inf)
            best_a = np.argmax(Q, axis=1)
            improve = Q[rng, best_a] > V + _PI_TOL * scale
            if not improve.any():
                return a, V, system
            a = np.where(improve, best_a, a).astype(np.int32)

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
        a, _, system = self._price(f, None)
        self._add(a, system)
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
        value of the last priced Lagrangian signal, priced at ``lam``), ``rounds``,
        ``smoothed`` (rounds priced at smoothed duals),
        ``bound`` (the least Lagrangian bound found, J units of ``max J_f``), ``sign``,
        ``label``. Raises ``InfeasibleError`` (naming the first row, in the given order,
        that cannot be met given the earlier ones) or ``SolverError``.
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
        progress = _Progress(label, len(rows))
        rounds = smoothed = 0
        value = -np.inf
        a_prev = None
        V_price = None
        bound = np.inf
        for phase1 in (True, False):
            if phase1 and not idx:
                continue
            centre: np.ndarray | None = None  # the duals of the least Lagrangian bound
            mispriced = 0
            weight = self.smoothing  # halved at each mis-pricing of this solve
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
                value, moved = -float(res.fun), -float(res.fun) > value + self.tol * base
                progress.round(rounds, phase1, value, bound, len(self.acts))
                if phase1 and res.fun <= self.tol * base:
                    break
                gg = np.zeros(g.size) if phase1 else g
                if a_prev is None:  # start from the pool's best column for this signal
                    a_prev = self.acts[int(np.argmax(gg - C.T @ lam))]
                # Price at the smoothed duals while the bound gap is open (module doc).
                alpha = max(0.0, 1.0 - (mispriced + 1) * (1.0 - weight))
                alpha = alpha if alpha >= _MIN_SMOOTHING else 0.0
                gap_open = bound - value > self.tol * base
                # Smooth only while the master improves: a master stuck at its value (a
                # degenerate one, e.g. a held lexicographic stage) is best priced at its duals.
                smooth = not phase1 and centre is not None and alpha > 0 and gap_open and moved
                lam_sep = alpha * centre + (1 - alpha) * lam if smooth else lam
                nu = (0.0 if phase1 else 1.0) * f - np.einsum("k,ksa->sa", lam_sep, c_idx)
                a_new, V, system = self._price(nu, a_prev)
                a_prev = a_new
                if not phase1:
                    L = float(cmdp.d0 @ V) + float(lam_sep @ b)
                    if L < bound:
                        bound, centre = L, lam_sep
                    elif centre is None:
                        centre = lam_sep
                if smooth:
                    smoothed += 1
                    # A mis-pricing: no new column that improves the master at its duals.
                    added = self._add(a_new, system)
                    gain = self.returns(f, key)[-1] - self._cost_col(idx, -1) @ lam - mu
                    if added and gain > self.tol * base:
                        mispriced = 0
                    else:
                        mispriced, weight = mispriced + 1, 0.5 * weight
                    continue
                V_price = V
                scale = max(float(np.abs(nu).max()), 1e-12) / (1.0 - cmdp.gamma)
                gain = float(cmdp.d0 @ V) - mu
                if gain <= self.tol * max(scale, base * (not phase1)):
                    break
                if not self._add(a_new, system):
                    break
                mispriced = 0
            weight = self.smoothing  # halved at each mis-pricing of this solve
            if phase1 and res.fun > self.tol * base:
                self._diagnose(rows)
                raise InfeasibleError(
                    "the constraints cannot be met jointly",
                    constraint="joint",
                    least_value=float(res.fun),
                )
        progress.done(rounds, value, min(bound, value + max(gain, 0.0)), len(self.acts))
        self.rounds += rounds
        n = len(self.acts)
        return dict(
            w=np.clip(res.x[:n], 0.0, None),
            lam=lam,
            objective=sign * value,
            V=V_price,
            rounds=rounds,
            smoothed=smoothed,
            bound=min(bound, value + max(gain, 0.0)),
            sign=sign,
            label=label,
        )

    def _cost_col(self, idx: Sequence[int], k: int) -> np.ndarray:
        """``J_c_j`` of column ``k`` for ``j`` in ``idx``."""
        return np.array([self._cost_returns(j)[k] for j in idx])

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
                "smoothed_rounds": out["smoothed"],
            },
        )
        scale = max(cmdp.r_max, cmdp.c_max, 1e-12) / (1.0 - cmdp.gamma)
        check_exact(sol, out["label"], 1e-3 * scale)
        return sol


class _Progress:
    """Round-by-round logging of one column-generation solve (module doc: ``LOG_AFTER_S``)."""

    def __init__(self, label: str, n_rows: int):
        self.label, self.n_rows = label, n_rows
        self.t0 = time.perf_counter()

    def _level(self) -> int:
        return logging.INFO if time.perf_counter() - self.t0 >= LOG_AFTER_S else logging.DEBUG

    def round(self, k: int, phase1: bool, value: float, bound: float, pool: int) -> None:
        if phase1:
            log.log(
                self._level(),
                "column generation (%s, %d rows): round %d, phase 1 slack %.3g, %d columns",
                self.label,
                self.n_rows,
                k,
                -value,
                pool,
            )
            return
        log.log(
            self._level(),
            "column generation (%s, %d rows): round %d, master %.12g, bound "
            "%.12g, gap %.3g, %d columns, %.1f s",
            self.label,
            self.n_rows,
            k,
            value,
            bound,
            bound - value,
            pool,
            time.perf_counter() - self.t0,
        )

    def done(self, k: int, value: float, bound: float, pool: int) -> None:
        log.log(
            self._level(),
            "column generation (%s, %d rows): optimal after %d rounds, value "
            "%.12g, gap %.3g, %d columns, %.1f s",
            self.label,
            self.n_rows,
            k,
            value,
            bound - value,
            pool,
            time.perf_counter() - self.t0,
        )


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
