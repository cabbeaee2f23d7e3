"""The occupancy program of one model and restriction: the LP (HiGHS, Clarabel) and the KL
exponential-cone program (Clarabel), built once and solved many times.

Every solver status goes through :mod:`.statuses`; an infeasible program raises
:class:`ProgramInfeasible` (which :func:`solve_lp` turns into an ``InfeasibleError`` naming
the first constraint that cannot be met), any other failure :class:`ProgramFailed` (one
fallback solver, then ``SolverError``).
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import clarabel
import highspy
import numpy as np
import scipy.sparse as sp
from scipy.optimize import linprog

from ..cmdp import TabularCMDP
from ..errors import SolverError
from ..evaluation import evaluate
from . import statuses
from .base import (
    CLARABEL_TOL,
    Duals,
    KLBall,
    Restriction,
    Solution,
    Support,
    check_exact,
    check_support,
    diagnose_infeasible,
    objective_signal,
    parse_constraints,
    policy_from_occupancy,
    warn_status,
)

__all__ = [
    "OccupancyProgram",
    "RawSolution",
    "ProgramInfeasible",
    "ProgramFailed",
    "LP_SOLVERS",
    "CONE_SOLVERS",
    "solve_lp",
]

#: Solver names: ``"CLARABEL"`` is Clarabel's own Python API on matrices built here;
#: ``"CVXPY:CLARABEL"`` and ``"SCS"`` go through cvxpy (the fallback path).
LP_SOLVERS = ("HIGHS", "CLARABEL", "CVXPY:CLARABEL")
CONE_SOLVERS = ("CLARABEL", "CVXPY:CLARABEL", "SCS")


class ProgramInfeasible(Exception):
    """The solver reported the program infeasible."""


class ProgramFailed(Exception):
    """The solver failed (any status but optimal, inaccurate or infeasible)."""


# ---------------------------------------------------------------------------- the program
@dataclass(frozen=True, eq=False)
class RawSolution:
    """What a solver returned, in the scaled variables ``x = S mu`` (restricted columns)."""

    x: np.ndarray
    y_eq: np.ndarray  # d(min obj)/d b_eq, flow rows then face rows
    y_ub: np.ndarray  # d(min obj)/d b_ub (<= 0)
    y_kl: float | None
    fun: float
    status: str
    solver: str
    tried: tuple[str, ...]
    time: float


class OccupancyProgram:
    """The occupancy program of one model and restriction, built once, solved many times.

    The sparse flow matrix ``M = E - gamma P^T`` (over the allowed pairs only) is built
    vectorised at construction; :meth:`solve_raw` takes the objective, the cost
    thresholds and extra rows, so sweeps over thresholds reuse it. Sweeps call
    :meth:`solve` (or ``solve_cmdp(..., program=prog)``): with ``warm_start=True`` (the
    default here; ``solve_cmdp`` builds its own program cold) the HiGHS path keeps one
    ``highspy`` model per objective and constraint matrix and changes only the right-hand
    sides, re-solving by dual simplex from the last optimal basis (benchmarks/README.md
    measures the gain on a threshold sweep); the Clarabel path caches its static conic
    blocks, and the cvxpy fallback a compiled problem with ``cp.Parameter`` thresholds, per
    constraint pattern.
    """

    #: The ``backend`` of ``solve_cmdp`` that solves this program.
    backend = "lp"

    def __init__(self, cmdp: TabularCMDP, restrict: Restriction = None, *, warm_start: bool = True):
        if restrict is not None and not isinstance(restrict, (Support, KLBall)):
            raise TypeError(f"restrict: expected Support, KLBall or None, got {type(restrict)}")
        self.cmdp = cmdp
        self.restrict = restrict
        S, A = cmdp.S, cmdp.A
        mask = np.ones((S, A), dtype=bool) if restrict is None else restrict.allowed(cmdp)
        self.mask = mask
        self.pi_b = None if restrict is None else restrict.behaviour(cmdp)
        check_support(cmdp, mask)
        self.idx = np.flatnonzero(mask.reshape(-1))
        n = self.idx.size
        states = self.idx // A
        self.states = states
        G = sp.csr_matrix((np.ones(n), (states, np.arange(n))), shape=(S, n))
        self.G = G
        PT = sp.csr_matrix(cmdp.P_flat)[self.idx].T.tocsr()  # (S, n)
        self.M = (G - cmdp.gamma * PT).tocsr()
        self.b = S * cmdp.d0
        self.scale = float(S)
        self.r = cmdp.r.reshape(-1)[self.idx]
        self.c = cmdp.c.reshape(cmdp.K, S * A)[:, self.idx]
        self._cvx_cache: dict[Any, Any] = {}
        self.warm_start = bool(warm_start)
        self._highs_cache: dict[Any, Any] = {}

    def solve(
        self, kappa: Any = None, *, maximize: Any = "reward", solver: str | None = None
    ) -> Solution:
        """``solve_cmdp(cmdp, maximize=..., constraints=kappa, restrict=..., program=self)``.

        The sweep entry point: the flow matrix is built once; with ``warm_start`` (the
        default for a program built by the caller) each objective and constraint pattern
        keeps one HiGHS model whose right-hand sides alone change between calls, re-solved
        by dual simplex from the last optimal basis; the KL program keeps its conic
        matrices. The results equal fresh solves (tests/test_solvers.py).
        """
        return solve_lp(self, maximize, parse_constraints(self.cmdp, kappa), solver=solver)

    # -------------------------------------------------------------- signals
    def signal(self, maximize: Any) -> tuple[np.ndarray, float, str]:
        """``(f, sign, label)``: the maximised signal on the allowed pairs
        (:func:`~.base.objective_signal`)."""
        obj = objective_signal(self.cmdp, maximize)
        return obj.f.reshape(-1)[self.idx], obj.sign, obj.label

    # -------------------------------------------------------------- solve
    def solve_raw(
        self,
        f: np.ndarray,
        ub_rows: np.ndarray,
        ub_rhs: np.ndarray,
        *,
        eq_rows: np.ndarray | None = None,
        eq_rhs: np.ndarray | None = None,
        fixed_zero: np.ndarray | None = None,
        solver: str | None = None,
    ) -> RawSolution:
        """Maximise ``<x, f>/S`` s.t. flow, ``ub_rows @ x / S <= ub_rhs`` and face rows.

        Rows are in J units (``rows @ mu``); ``fixed_zero`` (bool over the allowed pairs)
        pins those pairs to zero. Returns the raw solution or raises on failure.
        """
        kl = isinstance(self.restrict, KLBall)
        order = CONE_SOLVERS if kl else LP_SOLVERS
        if solver is not None:
            solver = solver.upper()
            if solver not in order:
                raise ValueError(
                    f"solver: expected one of {order} for this program, got {solver!r}"
                )
            order = (solver,) + tuple(s for s in order if s != solver)
        order = order[:2]
        eq_rows = np.zeros((0, f.size)) if eq_rows is None else np.atleast_2d(eq_rows)
        eq_rhs = np.zeros(0) if eq_rhs is None else np.atleast_1d(eq_rhs)
        tried: list[str] = []
        statuses: list[str] = []
        for name in order:
            tried.append(name)
            try:
                if name == "HIGHS":
                    raw = self._highs(f, ub_rows, ub_rhs, eq_rows, eq_rhs, fixed_zero)
                elif name == "CLARABEL":
                    raw = self._clarabel(f, ub_rows, ub_rhs, eq_rows, eq_rhs, fixed_zero)
                else:
                    raw = self._cvxpy(name, f, ub_rows, ub_rhs, eq_rows, eq_rhs, fixed_zero)
            except ProgramInfeasible:
                raise
            except ProgramFailed as exc:
                statuses.append(f"{name}: {exc}")
                continue
            return RawSolution(**{**raw.__dict__, "tried": tuple(tried)})
        raise SolverError(
            f"occupancy program failed with every solver tried ({'; '.join(statuses)})",
            solver=tried[-1],
            status=statuses[-1] if statuses else None,
            tried=tuple(tried),
        )

    def _highs(self, f, ub_rows, ub_rhs, eq_rows, eq_rhs, fixed_zero) -> RawSolution:
        if self.warm_start:
            return self._highs_warm(f, ub_rows, ub_rhs, eq_rows, eq_rhs, fixed_zero)
        s = self.scale
        A_eq = (
            sp.vstack([self.M, sp.csr_matrix(eq_rows / s)]).tocsr() if eq_rows.shape[0] else self.M
        )
        b_eq = np.concatenate([self.b, eq_rhs]) if eq_rows.shape[0] else self.b
        A_ub = sp.csr_matrix(ub_rows / s) if ub_rows.shape[0] else None
        b_ub = ub_rhs if ub_rows.shape[0] else None
        ub = np.full(f.size, np.inf)
        if fixed_zero is not None:
            ub[fixed_zero] = 0.0
        bounds = np.column_stack([np.zeros(f.size), ub])
        t0 = time.perf_counter()
        res = linprog(
            -f / s,
            A_ub=A_ub,
            b_ub=b_ub,
            A_eq=A_eq,
            b_eq=b_eq,
            bounds=bounds,
            method="highs-ipm",
            options={"presolve": False},
        )
        dt = time.perf_counter() - t0
        result = statuses.outcome(statuses.LINPROG, res.status)
        if result == statuses.INFEASIBLE:
            raise ProgramInfeasible("HIGHS: infeasible")
        if result != statuses.OPTIMAL or res.x is None:
            raise ProgramFailed(f"status {res.status} ({res.message})")
        y_ub = np.asarray(res.ineqlin.marginals) if A_ub is not None else np.zeros(0)
        return RawSolution(
            x=np.clip(res.x, 0.0, None),
            y_eq=np.asarray(res.eqlin.marginals),
            y_ub=y_ub,
            y_kl=None,
            fun=float(res.fun),
            status="optimal",
            solver="HIGHS",
            tried=(),
            time=dt,
        )

    def _highs_warm(self, f, ub_rows, ub_rhs, eq_rows, eq_rhs, fixed_zero) -> RawSolution:
        """HiGHS through highspy, one model kept per objective and constraint matrix.

        Only the right-hand sides change between calls with the same key, so a sweep over
        thresholds re-solves by dual simplex from the previous optimal basis (still dual
        feasible after a change of ``b``). The first solve of a key is the cold default
        (interior point, crossover, presolve off).
        """
        s = self.scale
        n = f.size
        m_ub, m_eq = ub_rows.shape[0], eq_rows.shape[0]
        fz = b"" if fixed_zero is None else np.packbits(fixed_zero).tobytes()
        key = (f.tobytes(), ub_rows.tobytes(), eq_rows.tobytes(), m_ub, m_eq, fz)
        h = self._highs_cache.get(key)
        inf = highspy.kHighsInf
        S = self.cmdp.S
        row_hi = np.concatenate([self.b, np.asarray(eq_rhs, float), np.asarray(ub_rhs, float)])
        row_lo = np.concatenate([self.b, np.asarray(eq_rhs, float), np.full(m_ub, -inf)])
        if h is None:
            A_mat = sp.vstack(
                [self.M]
                + ([sp.csr_matrix(eq_rows / s)] if m_eq else [])
                + ([sp.csr_matrix(ub_rows / s)] if m_ub else []),
                format="csc",
            )
            lp = highspy.HighsLp()
            lp.num_col_, lp.num_row_ = n, A_mat.shape[0]
            lp.col_cost_ = -f / s
            lp.col_lower_ = np.zeros(n)
            ub = np.full(n, inf)
            if fixed_zero is not None:
                ub[fixed_zero] = 0.0
            lp.col_upper_ = ub
            lp.row_lower_, lp.row_upper_ = row_lo, row_hi
            lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
            lp.a_matrix_.start_ = A_mat.indptr
            lp.a_matrix_.index_ = A_mat.indices
            lp.a_matrix_.value_ = A_mat.data
            h = highspy.Highs()
            h.setOptionValue("output_flag", False)
            h.setOptionValue("presolve", "off")
            h.setOptionValue("solver", "ipm")
            h.passModel(lp)
            if len(self._highs_cache) >= 8:  # keep a few patterns (stages, sweeps)
                self._highs_cache.pop(next(iter(self._highs_cache)))
            self._highs_cache[key] = h
        else:
            rows = np.arange(S, S + m_eq + m_ub, dtype=np.int32)
            if rows.size:
                h.changeRowsBounds(rows.size, rows, row_lo[S:], row_hi[S:])
            h.setOptionValue("solver", "simplex")
        t0 = time.perf_counter()
        h.run()
        dt = time.perf_counter() - t0
        st = h.getModelStatus()
        result = statuses.outcome(statuses.HIGHSPY, st)
        if result == statuses.INFEASIBLE:
            raise ProgramInfeasible("HIGHS: infeasible")
        if result != statuses.OPTIMAL:
            self._highs_cache.pop(key, None)
            raise ProgramFailed(f"status {h.modelStatusToString(st)}")
        sol = h.getSolution()
        y = np.asarray(sol.row_dual)
        return RawSolution(
            x=np.clip(np.asarray(sol.col_value), 0.0, None),
            y_eq=y[: S + m_eq].copy(),
            y_ub=y[S + m_eq :].copy(),
            y_kl=None,
            fun=float(h.getInfo().objective_function_value),
            status="optimal",
            solver="HIGHS",
            tried=(),
            time=dt,
        )

    def _clarabel(self, f, ub_rows, ub_rhs, eq_rows, eq_rhs, fixed_zero) -> RawSolution:
        """Clarabel's own API: ``min q'z`` s.t. ``A z + s = b``, ``s`` in the product cone.

        Variables ``z = [x (n)]`` for an LP; for the KL program ``z = [x (n), x_s (S), t (n)]``
        with ``x_s = G x`` (state sums) and one exponential cone per pair,
        ``(-t_i, x_i, pi_b(a_i|s_i) x_s(s_i)) in K_exp``, i.e. ``t_i >= x_i log(x_i / y_i)``
        (``y exp(x / y) <= z`` in Clarabel's order), and ``sum_i t_i <= budget``. Rows, in
        cone order: zero cone (flow, face rows, fixed pairs, ``x_s - G x``), nonnegative
        cone (cost rows, ``x >= 0`` for an LP, the KL budget), then the exponential cones.
        The static blocks are cached per constraint pattern; every block is sparse (CSC).
        """
        kl = isinstance(self.restrict, KLBall)
        s = self.scale
        n, S = f.size, self.cmdp.S
        m_ub, m_eq = ub_rows.shape[0], eq_rows.shape[0]
        fz = np.zeros(0, dtype=np.int64) if fixed_zero is None else np.flatnonzero(fixed_zero)
        nz = n + (S + n if kl else 0)

        def pad(block):  # a block over x only, padded to every variable
            block = sp.csr_matrix(block)
            return sp.hstack([block, sp.csr_matrix((block.shape[0], nz - n))]) if kl else block

        key = ("clarabel", m_ub, m_eq, fz.tobytes())
        cache = self._cvx_cache.get(key)
        if cache is None:
            zero = [pad(self.M)]
            if fz.size:
                zero.append(
                    pad(
                        sp.csr_matrix(
                            (np.ones(fz.size), (np.arange(fz.size), fz)), shape=(fz.size, n)
                        )
                    )
                )
            nonneg_static = [] if kl else [pad(-sp.identity(n, format="csr"))]
            tail = []
            if kl:
                zero.append(sp.hstack([-self.G, sp.identity(S), sp.csr_matrix((S, n))]))
                nonneg_static.append(
                    sp.hstack([sp.csr_matrix((1, n + S)), sp.csr_matrix(np.ones((1, n)))])
                )
                pib = self.pi_b.reshape(-1)[self.idx]
                i = np.arange(n)
                rows = np.concatenate([3 * i, 3 * i + 1, 3 * i + 2])
                cols = np.concatenate([n + S + i, i, n + self.states])
                vals = np.concatenate([np.ones(n), -np.ones(n), -pib])
                tail.append(sp.csr_matrix((vals, (rows, cols)), shape=(3 * n, nz)))
            cache = (zero, nonneg_static, tail)
            self._cvx_cache[key] = cache
        zero, nonneg_static, tail = cache
        blocks = list(zero[:1])
        if m_eq:
            blocks.append(pad(eq_rows / s))
        blocks += zero[1:]
        n_zero = sum(b.shape[0] for b in blocks)
        nonneg = ([pad(ub_rows / s)] if m_ub else []) + nonneg_static
        n_nonneg = sum(b.shape[0] for b in nonneg)
        A_mat = sp.vstack(blocks + nonneg + tail, format="csc")
        b_vec = np.concatenate(
            [self.b, np.asarray(eq_rhs, dtype=np.float64), np.zeros(n_zero - S - m_eq)]
            + [np.asarray(ub_rhs, dtype=np.float64)]
            + ([np.zeros(n)] if not kl else [])
            + (
                [[self.restrict.eps_kl * s / (1.0 - self.cmdp.gamma)], np.zeros(3 * n)]
                if kl
                else []
            )
        )
        q = np.zeros(nz)
        q[:n] = -f / s
        cones = [clarabel.ZeroConeT(n_zero), clarabel.NonnegativeConeT(n_nonneg)]
        if kl:
            cones += [clarabel.ExponentialConeT() for _ in range(n)]
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.tol_gap_abs = CLARABEL_TOL
        settings.tol_gap_rel = CLARABEL_TOL
        settings.tol_feas = CLARABEL_TOL
        settings.tol_ktratio = 1e-8
        settings.max_iter = 500
        t0 = time.perf_counter()
        try:
            solver = clarabel.DefaultSolver(
                sp.csc_matrix((nz, nz)), q, A_mat, b_vec, cones, settings
            )
            sol = solver.solve()
        except Exception as exc:  # Clarabel raises plain exceptions on bad data
            raise ProgramFailed(f"CLARABEL error ({exc})") from exc
        dt = time.perf_counter() - t0
        st = str(sol.status)
        result = statuses.outcome(statuses.CLARABEL, st)
        if result == statuses.INFEASIBLE:
            raise ProgramInfeasible(f"CLARABEL: {st}")
        if result not in (statuses.OPTIMAL, statuses.INACCURATE):
            raise ProgramFailed(f"status {st}")
        z = np.asarray(sol.z)
        x = np.asarray(sol.x)[:n]
        # Clarabel's dual: max -b'z, so d(min q'x)/db = -z (scipy's convention).
        y_eq = -z[: S + m_eq]
        y_ub = -z[n_zero : n_zero + m_ub]
        y_kl = None
        if kl:
            y_kl = -float(z[n_zero + n_nonneg - 1]) * s / (1.0 - self.cmdp.gamma)
        return RawSolution(
            x=np.clip(x, 0.0, None),
            y_eq=y_eq,
            y_ub=y_ub,
            y_kl=y_kl,
            fun=float(sol.obj_val),
            status=result,
            solver="CLARABEL",
            tried=(),
            time=dt,
        )

    def _cvxpy(self, name, f, ub_rows, ub_rhs, eq_rows, eq_rhs, fixed_zero) -> RawSolution:
        import cvxpy as cp

        s = self.scale
        n = f.size
        key = (
            ub_rows.shape[0],
            eq_rows.shape[0],
            None if fixed_zero is None else fixed_zero.tobytes(),
        )
        prob = self._cvx_cache.get(key)
        if prob is None:
            x = cp.Variable(n, nonneg=True)
            f_p = cp.Parameter(n)
            cons = [self.M @ x == self.b]
            ub_p = eq_p = None
            ub_A = cp.Parameter(ub_rows.shape) if ub_rows.shape[0] else None
            eq_A = cp.Parameter(eq_rows.shape) if eq_rows.shape[0] else None
            if ub_A is not None:
                ub_p = cp.Parameter(ub_rows.shape[0])
                cons.append(ub_A @ x <= ub_p)
            if eq_A is not None:
                eq_p = cp.Parameter(eq_rows.shape[0])
                cons.append(eq_A @ x == eq_p)
            if fixed_zero is not None and fixed_zero.any():
                cons.append(x[np.flatnonzero(fixed_zero)] == 0)
            kl_p = None
            if isinstance(self.restrict, KLBall):
                pib = self.pi_b.reshape(-1)[self.idx]
                y = cp.multiply(pib, self.G.T @ (self.G @ x))
                kl_p = cp.Parameter(nonneg=True)
                cons.append(cp.sum(cp.rel_entr(x, y)) <= kl_p)
            prob = (cp.Problem(cp.Maximize(f_p @ x), cons), x, f_p, ub_A, ub_p, eq_A, eq_p, kl_p)
            self._cvx_cache[key] = prob
        problem, x, f_p, ub_A, ub_p, eq_A, eq_p, kl_p = prob
        f_p.value = f / s
        if ub_A is not None:
            ub_A.value = ub_rows / s
            ub_p.value = np.asarray(ub_rhs, dtype=np.float64)
        if eq_A is not None:
            eq_A.value = eq_rows / s
            eq_p.value = np.asarray(eq_rhs, dtype=np.float64)
        if kl_p is not None:
            # sum x log(x / (x_s pi_b)) = (S / (1 - gamma)) * occupancy KL.
            kl_p.value = self.restrict.eps_kl * s / (1.0 - self.cmdp.gamma)
        opts: dict[str, Any] = {}
        if name == "CVXPY:CLARABEL":
            opts = dict(
                tol_gap_abs=CLARABEL_TOL,
                tol_gap_rel=CLARABEL_TOL,
                tol_feas=CLARABEL_TOL,
                tol_ktratio=1e-8,
                max_iter=500,
            )
        elif name == "SCS":
            opts = dict(eps_abs=1e-9, eps_rel=1e-9, max_iters=100_000)
        t0 = time.perf_counter()
        try:
            with warnings.catch_warnings():
                # cvxpy's own "may be inaccurate" warning: the status below is mapped
                # to optimal_inaccurate and warned as SolverInaccurateWarning.
                warnings.filterwarnings("ignore", message="Solution may be inaccurate")
                problem.solve(solver=name.removeprefix("CVXPY:"), **opts)
        except cp.error.SolverError as exc:
            raise ProgramFailed(f"solver error ({exc})") from exc
        dt = time.perf_counter() - t0
        st = problem.status
        result = statuses.outcome(statuses.CVXPY, st)
        if result == statuses.INFEASIBLE:
            raise ProgramInfeasible(f"{name}: {st}")
        if result not in (statuses.OPTIMAL, statuses.INACCURATE) or x.value is None:
            raise ProgramFailed(f"status {st}")
        # SCS misses 1e-6 at its defaults: its answers are always marked inaccurate.
        status = statuses.INACCURATE if name == "SCS" else result
        cons = problem.constraints
        # cvxpy's duals: Lagrangian  obj - y (A x - b)  for a maximisation, y >= 0 on <=;
        # convert to scipy's convention d(min(-obj))/db.
        y_flow = -np.asarray(cons[0].dual_value)
        k = 1
        y_ub = np.zeros(0)
        if ub_A is not None:
            y_ub = -np.asarray(cons[k].dual_value)
            k += 1
        y_face = np.zeros(0)
        if eq_A is not None:
            y_face = -np.asarray(cons[k].dual_value)
        y_kl = None
        if kl_p is not None:
            y_kl = -float(cons[-1].dual_value) * s / (1.0 - self.cmdp.gamma)
        return RawSolution(
            x=np.clip(np.asarray(x.value), 0.0, None),
            y_eq=np.concatenate([np.ravel(y_flow), np.ravel(y_face)]),
            y_ub=np.ravel(y_ub),
            y_kl=y_kl,
            fun=-float(problem.value),
            status=status,
            solver=name,
            tried=(),
            time=dt,
        )

    # -------------------------------------------------------------- results
    def reduced_costs(self, f, raw: RawSolution, ub_rows, eq_rows) -> np.ndarray:
        """Reduced costs ``>= 0`` of the minimisation ``min <-f/S, x>`` at its duals."""
        s = self.scale
        rc = -f / s - self.M.T @ raw.y_eq[: self.cmdp.S]
        if ub_rows.shape[0]:
            rc = rc - (ub_rows / s).T @ raw.y_ub
        if eq_rows is not None and np.atleast_2d(eq_rows).shape[0]:
            rc = rc - (np.atleast_2d(eq_rows) / s).T @ raw.y_eq[self.cmdp.S :]
        return np.asarray(rc).ravel()

    def to_solution(
        self, raw: RawSolution, sign: float, cost_idx: Sequence[int], n_face: int = 0
    ) -> Solution:
        """Recover the policy, evaluate it exactly, and package the duals."""
        cmdp = self.cmdp
        S, A = cmdp.S, cmdp.A
        x_full = np.zeros(S * A)
        x_full[self.idx] = raw.x
        pi = policy_from_occupancy(x_full.reshape(S, A), self.mask, self.pi_b)
        ev = evaluate(cmdp, pi)
        lam = np.zeros(cmdp.K)
        lam[list(cost_idx)] = -raw.y_ub  # d(max obj)/d kappa >= 0
        lam = np.clip(lam, 0.0, None)
        value = -self.scale * raw.y_eq[:S]  # d(max obj)/d d0
        objective = sign * (-raw.fun)
        duals = Duals(
            cost=lam,
            value=value,
            kl=None if raw.y_kl is None else -raw.y_kl,
            face=-raw.y_eq[S : S + n_face].copy(),
        )
        return Solution(
            policy=ev.policy,
            occupancy=ev.occupancy,
            J_r=ev.J_r,
            J_c=ev.J_c,
            objective=objective,
            duals=duals,
            status=raw.status,
            solver=raw.solver,
            solve_time=raw.time,
            tried=raw.tried,
        )


def solve_lp(
    prog: OccupancyProgram,
    maximize: Any,
    cons: dict[int, float],
    *,
    solver: str | None = None,
) -> Solution:
    """Solve ``prog`` for ``maximize`` s.t. ``J_c_j <= cons[j]``; the ``backend="lp"`` path
    of ``solve_cmdp`` (its doc gives the arguments and errors).

    An infeasible program is diagnosed: the first constraint, in priority order, whose
    least achievable value given the earlier ones exceeds its threshold is named in the
    ``InfeasibleError``.
    """
    cmdp = prog.cmdp
    f, sign, label = prog.signal(maximize)
    idx = list(cons)
    rows = prog.c[idx] if idx else np.zeros((0, f.size))
    rhs = np.array([cons[j] for j in idx])
    try:
        raw = prog.solve_raw(f, rows, rhs, solver=solver)
    except ProgramInfeasible:
        _diagnose(prog, cons, solver)
        raise SolverError(
            "the program was reported infeasible, but every constraint is "
            "feasible on its own in priority order",
            solver=solver,
        ) from None
    sol = prog.to_solution(raw, sign, idx)
    warn_status(sol)
    check_exact(sol, label, max(cmdp.r_max, cmdp.c_max, 1e-12))
    return sol


def _diagnose(prog: OccupancyProgram, cons: dict[int, float], solver: str | None) -> None:
    """Raise InfeasibleError for the first constraint that cannot be met given earlier ones."""

    def least_given(j: int, held: list[int]) -> float | None:
        rows = prog.c[held] if held else np.zeros((0, prog.idx.size))
        try:
            raw = prog.solve_raw(-prog.c[j], rows, np.array([cons[i] for i in held]), solver=solver)
        except ProgramInfeasible:
            return None
        return float(raw.fun)  # min J_c_j

    detail = (
        "" if prog.restrict is None else f" under the restriction {type(prog.restrict).__name__}"
    )
    diagnose_infeasible(least_given, cons, detail)
