"""Exact optima of a TabularCMDP as convex programs over occupancy measures.

The programs (all in the units of DESIGN.md: ``J = <d, nu> / (1 - gamma)``):

* ``solve_cmdp``: the occupancy-measure LP of a CMDP, the offline problem eq_2 without
  (or with) its proximity constraint::

      max_{mu >= 0}  <mu, f>
      s.t.  sum_a mu(s', a) - gamma sum_{s, a} P(s' | s, a) mu(s, a) = d0(s')   (flow)
            <mu, c_j> <= kappa_j                                               (costs)

  over the unnormalised occupancy ``mu = d / (1 - gamma)``, so that ``<mu, nu> = J_nu``.
  The solver sees ``x = S mu`` (the flow rows are rescaled so their right-hand side
  ``S d0`` is 1 for a uniform ``d0``: with the raw ``(1 - gamma) / S`` right-hand side an
  interior-point solver's absolute feasibility tolerance is ~1e-3 relative per row).
* ``solve_lexicographic``: Definition 3 (``definition_3``, LexiSafe-MC) literally, and
  Definition 1 (``definition_1``, LexiSafe-SC) as its case K = 1: stage ``j`` minimises
  ``J_c[order[j]]`` over the policies meeting every earlier stage's constraint
  ``J_c[order[i]] <= kappa[order[i]]``; the last stage maximises ``J_r``.
* Restrictions to the behaviour policy (the "offline" part of eq_2):

  - ``Support(pi_b=... | mask=... | counts=...)``: occupancy zero on pairs the behaviour
    policy (or the dataset) never takes. Linear; the pairs are simply left out of the LP.
  - ``KLBall(pi_b, eps_kl)``: the occupancy-weighted KL constraint

        E_{s ~ d^pi}[KL(pi(.|s) || pi_b(.|s))] = sum_{s,a} d(s,a) log(d(s,a) / (d_s(s) pi_b(a|s)))
                                              <= eps_kl,

    jointly convex in ``d`` (a sum of relative entropies of ``d`` against the linear map
    ``d_s pi_b``), solved as an exponential-cone program (Clarabel). It implies
    ``Support(pi_b)``.

**How KLBall differs from the paper.** definition_1 / definition_3 / eq_2 bound
``E_{s ~ D}[KL(pi(.|s) || pi_b(.|s))]``: the per-state KL is weighted by the *dataset's*
state distribution ``D`` (``d^{pi_b}`` in the limit of infinite data), which does not move
with ``pi``. Written in occupancy space that is ``sum_s D(s) KL(d(s,.)/d_s(s) || pi_b(.|s))``,
which is not convex in ``d`` (the weights ``D(s) / d_s(s)`` depend on the variable), while
in policy space the constraint is convex but ``J(pi)`` is not concave. ``KLBall`` weights
the same per-state KL by ``d^pi`` itself, the policy's own state occupancy, which keeps the
problem convex and exactly solvable. The two agree when ``pi = pi_b`` (both are 0) and
differ in general: a policy that moves its occupancy towards states where it departs
from ``pi_b`` pays more under ``KLBall`` than under the paper's weighting, and vice versa.
For small problems, :func:`solve_kl_dataset_weighted` solves the paper's version
**locally** (SLSQP over the policy simplex from several starts; a clearly labelled local
optimum, a lower bound on the true maximum, not a certificate).

**Solvers** (measured on this machine; see benchmarks/README.md and DESIGN.md). LPs go to
HiGHS directly (``scipy.optimize.linprog``, interior point with crossover, presolve off:
0.55 s at S = 1000, A = 10 against 1.8-3.3 s for dual simplex or with presolve), on
sparse matrices built once and vectorised; there is no cvxpy in that path. The fallback
(and ``solver="CLARABEL"``) is Clarabel's own Python API on the same sparse matrices (CSC),
tolerances 1e-10. The KL program goes to Clarabel's API directly as well (one exponential
cone per allowed pair, ``OccupancyProgram._clarabel``: 6.3 s and 0.26 GB at S = 1000,
A = 10, against 37 s and 3.3 GB through cvxpy's canonicalisation in the same run), with
Clarabel through cvxpy (``"CVXPY:CLARABEL"``) as its fallback; ``solver="SCS"`` (through
cvxpy) misses 1e-6 at its defaults, so its answers carry an "inaccurate" warning. Every
status is mapped:
optimal -> a result; infeasible -> ``InfeasibleError`` naming the first constraint (in
priority order) that cannot be met and its least achievable value; anything else ->
one fallback, then ``SolverError`` with the statuses and the solvers tried; an inaccurate
optimum warns (``SolverInaccurateWarning``).

**Verification.** Every answer is checked by exact policy evaluation (``evaluation.evaluate``)
of the recovered stationary policy; the ``Solution`` reports those exact values (the
program's own value is kept as ``objective``), and a disagreement above ``VERIFY_RTOL``
warns.

**Policy recovery and unvisited states.** ``pi(a|s) = d(s, a) / d_s(s)`` where
``d_s(s) > UNVISITED_RTOL * max d_s``. States below that (never visited by the optimal
occupancy, so their actions do not change any return) get the behaviour policy of the
restriction, restricted to its allowed actions and renormalised, or, without a behaviour
policy, the uniform policy over the allowed actions (over all actions if none is allowed).
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp
from scipy.optimize import linprog

from .cmdp import TabularCMDP
from .errors import InfeasibleError, SolverError
from .evaluation import check_policy, evaluate

__all__ = [
    "Support",
    "KLBall",
    "Duals",
    "Solution",
    "StageResult",
    "LexicographicResult",
    "OccupancyProgram",
    "SolverInaccurateWarning",
    "solve_cmdp",
    "solve_lexicographic",
    "solve_kl_dataset_weighted",
    "occupancy_kl",
    "policy_from_occupancy",
    "VERIFY_RTOL",
    "UNVISITED_RTOL",
]

#: Relative disagreement between a program's value and the exact evaluation that warns.
VERIFY_RTOL = 1e-7
#: A state whose occupancy is below this fraction of the largest counts as unvisited.
UNVISITED_RTOL = 1e-12
#: Clarabel tolerances (DESIGN.md: looser ones lose ~1e-3 relative per flow row).
CLARABEL_TOL = 1e-10
#: Reduced costs above this (relative to the objective scale) leave the optimal face.
FACE_RTOL = 1e-9
#: A relaxed lexicographic stage of a KL (conic) program is held at its optimum plus this
#: (relative to ``c_max / (1 - gamma)``): conic solvers give no vertex, so no exact face.
KL_STAGE_RTOL = 1e-7

#: Solver names: ``"CLARABEL"`` is Clarabel's own Python API on matrices built here;
#: ``"CVXPY:CLARABEL"`` and ``"SCS"`` go through cvxpy (the fallback path).
_LP_SOLVERS = ("HIGHS", "CLARABEL", "CVXPY:CLARABEL")
_CONE_SOLVERS = ("CLARABEL", "CVXPY:CLARABEL", "SCS")


class SolverInaccurateWarning(RuntimeWarning):
    """A solver returned an inaccurate optimum, or exact evaluation disagreed with it."""


# ---------------------------------------------------------------------------- restrictions
@dataclass(frozen=True, eq=False)
class Support:
    """Occupancy is zero outside a set of allowed ``(s, a)`` pairs (a linear restriction).

    Give exactly one of:
        pi_b: a behaviour policy ``(S, A)``; allowed where ``pi_b(a|s) > 0``.
        mask: a boolean ``(S, A)``; allowed where True.
        counts: dataset visit counts ``(S, A)``; allowed where ``counts > 0``.
    """

    pi_b: Any = None
    mask: Any = None
    counts: Any = None

    def __post_init__(self) -> None:
        given = [x is not None for x in (self.pi_b, self.mask, self.counts)]
        if sum(given) != 1:
            raise ValueError("Support: give exactly one of pi_b, mask or counts")
        if self.counts is not None:
            counts = np.asarray(self.counts, dtype=np.float64)
            if (counts < 0).any() or not np.isfinite(counts).all():
                raise ValueError("Support: counts must be finite and >= 0")

    def allowed(self, cmdp: TabularCMDP) -> np.ndarray:
        """The boolean ``(S, A)`` mask of allowed pairs for ``cmdp``."""
        if self.pi_b is not None:
            return check_policy(cmdp, self.pi_b, "Support.pi_b") > 0
        arr = np.asarray(self.mask if self.mask is not None else self.counts)
        if arr.shape != (cmdp.S, cmdp.A):
            raise ValueError(
                f"Support: expected shape (S, A) = ({cmdp.S}, {cmdp.A}), got {arr.shape}"
            )
        return arr.astype(bool) if self.mask is not None else arr > 0

    def behaviour(self, cmdp: TabularCMDP) -> np.ndarray | None:
        """The behaviour policy for unvisited states: ``pi_b``, or normalised counts."""
        if self.pi_b is not None:
            return check_policy(cmdp, self.pi_b, "Support.pi_b")
        if self.counts is not None:
            counts = np.asarray(self.counts, dtype=np.float64)
            tot = counts.sum(axis=1, keepdims=True)
            return np.where(tot > 0, counts / np.where(tot > 0, tot, 1.0), 1.0 / cmdp.A)
        return None


@dataclass(frozen=True, eq=False)
class KLBall:
    """``E_{s~d^pi}[KL(pi(.|s) || pi_b(.|s))] <= eps_kl`` (occupancy-weighted; see module doc).

    Attributes:
        pi_b: behaviour policy ``(S, A)``; pairs with ``pi_b = 0`` are excluded (KL = inf).
        eps_kl: the budget ``eps`` of eq_2, in nats, ``>= 0``.
    """

    pi_b: Any
    eps_kl: float

    def __post_init__(self) -> None:
        eps = float(self.eps_kl)
        if not np.isfinite(eps) or eps < 0:
            raise ValueError(f"KLBall: eps_kl = {self.eps_kl!r} must be finite and >= 0")
        object.__setattr__(self, "eps_kl", eps)

    def allowed(self, cmdp: TabularCMDP) -> np.ndarray:
        """Pairs with ``pi_b(a|s) > 0``."""
        return check_policy(cmdp, self.pi_b, "KLBall.pi_b") > 0

    def behaviour(self, cmdp: TabularCMDP) -> np.ndarray:
        """``pi_b`` as a validated array."""
        return check_policy(cmdp, self.pi_b, "KLBall.pi_b")


Restriction = Support | KLBall | None


def occupancy_kl(d: np.ndarray, pi_b: np.ndarray) -> float:
    """``sum_{s,a} d log(d / (d_s pi_b))`` for a normalised occupancy ``d (S, A)`` (nats).

    The KLBall quantity ``E_{s~d}[KL(pi(.|s) || pi_b(.|s))]``; ``inf`` if ``d`` puts mass
    where ``pi_b`` has none.
    """
    d = np.asarray(d, dtype=np.float64)
    d_s = d.sum(axis=1, keepdims=True)
    pos = d > 0
    if (pos & (pi_b <= 0)).any():
        return float("inf")
    denom = np.where(pos, d_s * pi_b, 1.0)
    return float(np.sum(np.where(pos, d * np.log(np.where(pos, d, 1.0) / denom), 0.0)))


# ---------------------------------------------------------------------------- results
@dataclass(frozen=True, eq=False)
class Duals:
    """Dual variables of the occupancy program, in the units of J.

    Attributes:
        cost: ``(K,)`` Lagrange multipliers ``lambda_j >= 0`` of ``J_c_j <= kappa_j``:
            ``d objective / d kappa_j`` (0 for unconstrained costs). The optimal occupancy
            maximises the Lagrangian ``J_f - sum_j lambda_j (J_c_j - kappa_j)``, ``f`` the
            maximised signal (``r``, or ``-c_j`` when a cost is minimised).
        value: ``(S,)`` the flow duals, a value function: ``V(s) = d objective / d d0(s)``;
            on visited states it is the value of the optimal policy for the signal
            ``f - sum_j lambda_j c_j``, and ``d0 @ V + lambda @ kappa`` is the objective
            (in the sense of the maximised signal ``f``).
        kl: multiplier of the KL constraint (``d objective / d eps_kl``), or None.
        face: ``(m,)`` multipliers of held (optimal-face) lexicographic stages, if any.
    """

    cost: np.ndarray
    value: np.ndarray
    kl: float | None = None
    face: np.ndarray = field(default_factory=lambda: np.zeros(0))


@dataclass(frozen=True, eq=False)
class Solution:
    """An exact optimum (STYLE.md item 3).

    Attributes:
        policy: ``(S, A)`` the recovered stationary policy (module doc: unvisited states).
        occupancy: ``(S, A)`` its normalised occupancy ``d^pi``, from exact evaluation.
        J_r: exact ``J_r(pi)``.  J_c: exact ``J_c(pi)`` ``(K,)``.
        objective: the program's optimal value (J units, sign of the stated objective:
            ``J_r`` when maximising the reward, ``J_c_j`` when minimising cost ``j``).
        duals: :class:`Duals`.
        status: ``"optimal"`` or ``"optimal_inaccurate"``.
        solver: the solver that produced it.  tried: solvers tried, in order.
        solve_time: seconds of solver time (build excluded).
    """

    policy: np.ndarray
    occupancy: np.ndarray
    J_r: float
    J_c: np.ndarray
    objective: float
    duals: Duals
    status: str
    solver: str
    solve_time: float
    tried: tuple[str, ...] = ()


@dataclass(frozen=True, eq=False)
class StageResult:
    """One lexicographic stage of Definition 3.

    Attributes:
        cost: the cost index minimised at this stage.
        kappa: its threshold.
        optimum: the least achievable ``J_c[cost]`` over the earlier stages' feasible set.
        threshold: the threshold later stages were held to (``kappa``, or
            ``optimum + slack`` when relaxed; ``optimum`` itself on the optimal face).
        relaxed: whether ``optimum > kappa`` forced a relaxation (``on_infeasible="relax"``).
        held_on_face: whether later stages were restricted to this stage's optimal face.
        multipliers: ``(j,)`` multipliers of the earlier stages' constraints in this
            stage's program (``d optimum / d threshold_i``, ``<= 0``: looser earlier
            thresholds can only lower this stage's optimum).
        binding: whether this stage's constraint binds in the final solution
            (``|J_c - threshold| <= tol`` or a positive final multiplier).
        solution: the stage's own optimal :class:`Solution`.
    """

    cost: int
    kappa: float
    optimum: float
    threshold: float
    relaxed: bool
    held_on_face: bool
    multipliers: np.ndarray
    binding: bool
    solution: Solution


@dataclass(frozen=True, eq=False)
class LexicographicResult:
    """Definition 3's answer: every stage, and the final reward-maximising ``solution``."""

    order: tuple[int, ...]
    stages: tuple[StageResult, ...]
    solution: Solution

    @property
    def policy(self) -> np.ndarray:
        """The final policy ``pi*``."""
        return self.solution.policy


# ---------------------------------------------------------------------------- the program
@dataclass(frozen=True, eq=False)
class _Raw:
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
    sides, re-solving by dual simplex from the last optimal basis (671 against 47 solves/s
    for a 100-threshold sweep at S = 100, A = 10); the Clarabel path caches its static
    conic blocks, and the cvxpy fallback a compiled problem with ``cp.Parameter``
    thresholds, per constraint pattern.
    """

    def __init__(self, cmdp: TabularCMDP, restrict: Restriction = None, *, warm_start: bool = True):
        if restrict is not None and not isinstance(restrict, (Support, KLBall)):
            raise TypeError(f"restrict: expected Support, KLBall or None, got {type(restrict)}")
        self.cmdp = cmdp
        self.restrict = restrict
        S, A = cmdp.S, cmdp.A
        mask = np.ones((S, A), dtype=bool) if restrict is None else restrict.allowed(cmdp)
        self.mask = mask
        self.pi_b = None if restrict is None else restrict.behaviour(cmdp)
        _check_support(cmdp, mask)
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
        return solve_cmdp(
            self.cmdp,
            maximize=maximize,
            constraints=kappa,
            restrict=self.restrict,
            solver=solver,
            program=self,
        )

    # -------------------------------------------------------------- signals
    def signal(self, maximize: Any) -> tuple[np.ndarray, float, str]:
        """``(f, sign, label)``: the maximised signal on the allowed pairs.

        ``"reward"`` -> ``r``; an int ``j`` -> ``-c_j`` (cost ``j`` is minimised, and the
        reported objective is ``J_c_j``); an ``(S, A)`` array -> that array, maximised.
        """
        if isinstance(maximize, str):
            if maximize != "reward":
                raise ValueError(
                    f"maximize: expected 'reward', a cost index or an array, got {maximize!r}"
                )
            return self.r, 1.0, "J_r"
        if isinstance(maximize, (int, np.integer)):
            j = int(maximize)
            if not 0 <= j < self.cmdp.K:
                raise ValueError(f"maximize: cost index {j} out of range for K = {self.cmdp.K}")
            return -self.c[j], -1.0, f"J_c[{j}]"
        arr = np.asarray(maximize, dtype=np.float64)
        if arr.shape != (self.cmdp.S, self.cmdp.A) or not np.isfinite(arr).all():
            raise ValueError(
                f"maximize: an array must be finite with shape "
                f"({self.cmdp.S}, {self.cmdp.A}), got {arr.shape}"
            )
        return arr.reshape(-1)[self.idx], 1.0, "<d, f>/(1-gamma)"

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
    ) -> _Raw:
        """Maximise ``<x, f>/S`` s.t. flow, ``ub_rows @ x / S <= ub_rhs`` and face rows.

        Rows are in J units (``rows @ mu``); ``fixed_zero`` (bool over the allowed pairs)
        pins those pairs to zero. Returns the raw solution or raises on failure.
        """
        kl = isinstance(self.restrict, KLBall)
        order = _CONE_SOLVERS if kl else _LP_SOLVERS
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
            except _Infeasible:
                raise
            except _Failed as exc:
                statuses.append(f"{name}: {exc}")
                continue
            return _Raw(**{**raw.__dict__, "tried": tuple(tried)})
        raise SolverError(
            f"occupancy program failed with every solver tried ({'; '.join(statuses)})",
            solver=tried[-1],
            status=statuses[-1] if statuses else None,
            tried=tuple(tried),
        )

    def _highs(self, f, ub_rows, ub_rhs, eq_rows, eq_rhs, fixed_zero) -> _Raw:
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
        if res.status == 2:
            raise _Infeasible("HIGHS: infeasible")
        if res.status != 0 or res.x is None:
            raise _Failed(f"status {res.status} ({res.message})")
        y_ub = np.asarray(res.ineqlin.marginals) if A_ub is not None else np.zeros(0)
        return _Raw(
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

    def _highs_warm(self, f, ub_rows, ub_rhs, eq_rows, eq_rhs, fixed_zero) -> _Raw:
        """HiGHS through highspy, one model kept per objective and constraint matrix.

        Only the right-hand sides change between calls with the same key, so a sweep over
        thresholds re-solves by dual simplex from the previous optimal basis (still dual
        feasible after a change of ``b``). The first solve of a key is the cold default
        (interior point, crossover, presolve off).
        """
        import highspy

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
        if st == highspy.HighsModelStatus.kInfeasible:
            raise _Infeasible("HIGHS: infeasible")
        if st != highspy.HighsModelStatus.kOptimal:
            self._highs_cache.pop(key, None)
            raise _Failed(f"status {h.modelStatusToString(st)}")
        sol = h.getSolution()
        y = np.asarray(sol.row_dual)
        return _Raw(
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

    def _clarabel(self, f, ub_rows, ub_rhs, eq_rows, eq_rhs, fixed_zero) -> _Raw:
        """Clarabel's own API: ``min q'z`` s.t. ``A z + s = b``, ``s`` in the product cone.

        Variables ``z = [x (n)]`` for an LP; for the KL program ``z = [x (n), x_s (S), t (n)]``
        with ``x_s = G x`` (state sums) and one exponential cone per pair,
        ``(-t_i, x_i, pi_b(a_i|s_i) x_s(s_i)) in K_exp``, i.e. ``t_i >= x_i log(x_i / y_i)``
        (``y exp(x / y) <= z`` in Clarabel's order), and ``sum_i t_i <= budget``. Rows, in
        cone order: zero cone (flow, face rows, fixed pairs, ``x_s - G x``), nonnegative
        cone (cost rows, ``x >= 0`` for an LP, the KL budget), then the exponential cones.
        The static blocks are cached per constraint pattern; every block is sparse (CSC).
        """
        import clarabel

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
            raise _Failed(f"CLARABEL error ({exc})") from exc
        dt = time.perf_counter() - t0
        st = str(sol.status)
        if st in ("PrimalInfeasible", "AlmostPrimalInfeasible"):
            raise _Infeasible(f"CLARABEL: {st}")
        if st not in ("Solved", "AlmostSolved"):
            raise _Failed(f"status {st}")
        z = np.asarray(sol.z)
        x = np.asarray(sol.x)[:n]
        # Clarabel's dual: max -b'z, so d(min q'x)/db = -z (scipy's convention).
        y_eq = -z[: S + m_eq]
        y_ub = -z[n_zero : n_zero + m_ub]
        y_kl = None
        if kl:
            y_kl = -float(z[n_zero + n_nonneg - 1]) * s / (1.0 - self.cmdp.gamma)
        return _Raw(
            x=np.clip(x, 0.0, None),
            y_eq=y_eq,
            y_ub=y_ub,
            y_kl=y_kl,
            fun=float(sol.obj_val),
            status="optimal" if st == "Solved" else "optimal_inaccurate",
            solver="CLARABEL",
            tried=(),
            time=dt,
        )

    def _cvxpy(self, name, f, ub_rows, ub_rhs, eq_rows, eq_rhs, fixed_zero) -> _Raw:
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
            raise _Failed(f"solver error ({exc})") from exc
        dt = time.perf_counter() - t0
        st = problem.status
        if st in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
            raise _Infeasible(f"{name}: {st}")
        if st not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or x.value is None:
            raise _Failed(f"status {st}")
        status = "optimal"
        if st == cp.OPTIMAL_INACCURATE or name == "SCS":
            status = "optimal_inaccurate"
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
        return _Raw(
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
    def reduced_costs(self, f, raw: _Raw, ub_rows, eq_rows) -> np.ndarray:
        """Reduced costs ``>= 0`` of the minimisation ``min <-f/S, x>`` at its duals."""
        s = self.scale
        rc = -f / s - self.M.T @ raw.y_eq[: self.cmdp.S]
        if ub_rows.shape[0]:
            rc = rc - (ub_rows / s).T @ raw.y_ub
        if eq_rows is not None and np.atleast_2d(eq_rows).shape[0]:
            rc = rc - (np.atleast_2d(eq_rows) / s).T @ raw.y_eq[self.cmdp.S :]
        return np.asarray(rc).ravel()

    def to_solution(
        self, raw: _Raw, sign: float, cost_idx: Sequence[int], n_face: int = 0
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


class _Infeasible(Exception):
    pass


class _Failed(Exception):
    pass


def _check_support(cmdp: TabularCMDP, mask: np.ndarray) -> None:
    """Raise if a state reachable under the allowed actions has no allowed action."""
    empty = ~mask.any(axis=1)
    if not empty.any():
        return
    S, A = cmdp.S, cmdp.A
    # Reachability over allowed pairs, from supp(d0).
    Pm = sp.csr_matrix(cmdp.P_flat)[np.flatnonzero(mask.reshape(-1))]
    src = np.flatnonzero(mask.reshape(-1)) // A
    G = sp.csr_matrix(
        (np.ones(Pm.nnz), (np.repeat(src, np.diff(Pm.indptr)), Pm.indices)), shape=(S, S)
    )
    reach = cmdp.d0 > 0
    frontier = reach.copy()
    if cmdp.gamma > 0:
        while frontier.any():
            nxt = (G.T @ frontier.astype(float)) > 0
            frontier = nxt & ~reach
            reach |= nxt
    bad = empty & reach
    if bad.any():
        s = int(np.argmax(bad))
        raise InfeasibleError(
            f"restrict: the support allows no action in state {s}, which is reachable from "
            f"d0 under the allowed actions ({int(bad.sum())} such state(s)); no policy "
            "meets the restriction",
            constraint="support",
            least_value=None,
        )


def policy_from_occupancy(
    d: np.ndarray, mask: np.ndarray | None = None, pi_b: np.ndarray | None = None
) -> np.ndarray:
    """``pi(a|s) = d(s,a) / d_s(s)``; unvisited states follow the module doc's rule."""
    d = np.clip(np.asarray(d, dtype=np.float64), 0.0, None)
    S, A = d.shape
    mask = np.ones((S, A), dtype=bool) if mask is None else mask
    d = np.where(mask, d, 0.0)
    d_s = d.sum(axis=1)
    visited = d_s > UNVISITED_RTOL * max(float(d_s.max(initial=0.0)), 1e-300)
    if pi_b is not None:
        fill = np.where(mask, pi_b, 0.0)
    else:
        fill = mask.astype(np.float64)
    tot = fill.sum(axis=1, keepdims=True)
    fill = np.where(tot > 0, fill / np.where(tot > 0, tot, 1.0), 1.0 / A)
    pi = np.where(visited[:, None], d / np.where(visited, d_s, 1.0)[:, None], fill)
    return pi / pi.sum(axis=1, keepdims=True)


def _verify(sol: Solution, label: str, cmdp: TabularCMDP) -> None:
    """Warn if the exact evaluation disagrees with the program's value."""
    if label == "J_r":
        exact = sol.J_r
    elif label.startswith("J_c["):
        exact = float(sol.J_c[int(label[4:-1])])
    else:
        return
    tol = VERIFY_RTOL * max(abs(exact), max(cmdp.r_max, cmdp.c_max, 1e-12))
    if abs(exact - sol.objective) > tol:
        warnings.warn(
            f"exact evaluation of the recovered policy gives {label} = {exact!r}, the "
            f"{sol.solver} program {sol.objective!r} (difference {exact - sol.objective:.3g})",
            SolverInaccurateWarning,
            stacklevel=3,
        )


def _warn_status(sol: Solution) -> None:
    if sol.status != "optimal":
        warnings.warn(f"{sol.solver} returned {sol.status}", SolverInaccurateWarning, stacklevel=3)


# ---------------------------------------------------------------------------- public API
def _constraints(cmdp: TabularCMDP, constraints: Any) -> dict[int, float]:
    """``{cost index: kappa}`` from None (the model's kappa), a mapping or a ``(K,)`` array."""
    if constraints is None:
        items = enumerate(cmdp.kappa)
    elif isinstance(constraints, Mapping):
        items = constraints.items()
    else:
        arr = np.asarray(constraints, dtype=np.float64).reshape(-1)
        if arr.shape != (cmdp.K,):
            raise ValueError(f"constraints: expected {cmdp.K} thresholds, got shape {arr.shape}")
        items = enumerate(arr)
    out: dict[int, float] = {}
    for j, k in items:
        j = int(j)
        if not 0 <= j < cmdp.K:
            raise ValueError(f"constraints: cost index {j} out of range for K = {cmdp.K}")
        k = float(k)
        if np.isnan(k):
            raise ValueError(f"constraints: kappa for cost {j} is NaN")
        if np.isfinite(k):
            out[j] = k
    return dict(sorted(out.items()))


def solve_cmdp(
    cmdp: TabularCMDP,
    *,
    maximize: Any = "reward",
    constraints: Any = None,
    restrict: Restriction = None,
    solver: str | None = None,
    backend: str = "lp",
    program: OccupancyProgram | None = None,
) -> Solution:
    """The optimum of the CMDP occupancy program (module doc; eq_2 with its restriction).

    Args:
        cmdp: the model.
        maximize: ``"reward"`` (maximise ``J_r``), a cost index ``j`` (*minimise*
            ``J_c_j``), or an ``(S, A)`` signal to maximise.
        constraints: ``None`` (the model's ``kappa``), a mapping ``{j: kappa_j}``, or a
            ``(K,)`` array; ``inf`` thresholds are no constraint.
        restrict: ``None``, :class:`Support` or :class:`KLBall`.
        solver: ``"HIGHS"`` (LP default) or ``"CLARABEL"``; for KL programs ``"CLARABEL"``
            (default) or ``"SCS"``. The other one is the fallback.
        backend: ``"lp"`` (this module) or ``"decomposition"`` (column generation over
            deterministic policies, :mod:`lexi_tabular.decomposition`, for large models).
        program: a prebuilt :class:`OccupancyProgram` for ``cmdp`` and ``restrict`` (sweeps;
            its restriction is used), or for ``backend="decomposition"`` a
            :class:`lexi_tabular.decomposition.ColumnPool` whose columns are reused.

    Raises:
        InfeasibleError: names the first constraint (by cost index) whose least achievable
            value, given the restriction and the lower-indexed constraints, exceeds kappa.
        SolverError: after the fallback solver also failed.
    """
    cons = _constraints(cmdp, constraints)
    if backend == "decomposition":
        from .decomposition import solve_cmdp_decomposition

        return solve_cmdp_decomposition(
            cmdp, maximize=maximize, constraints=cons, restrict=restrict, pool=program
        )
    if backend != "lp":
        raise ValueError(f"backend: expected 'lp' or 'decomposition', got {backend!r}")
    prog = program if program is not None else OccupancyProgram(cmdp, restrict, warm_start=False)
    if prog.cmdp is not cmdp:
        raise ValueError("program: built for another model")
    f, sign, label = prog.signal(maximize)
    idx = list(cons)
    rows = prog.c[idx] if idx else np.zeros((0, f.size))
    rhs = np.array([cons[j] for j in idx])
    try:
        raw = prog.solve_raw(f, rows, rhs, solver=solver)
    except _Infeasible:
        _diagnose(prog, cons, solver)
        raise SolverError(
            "the program was reported infeasible, but every constraint is "
            "feasible on its own in priority order",
            solver=solver,
        ) from None
    sol = prog.to_solution(raw, sign, idx)
    _warn_status(sol)
    _verify(sol, label, cmdp)
    return sol


def _diagnose(prog: OccupancyProgram, cons: dict[int, float], solver: str | None) -> None:
    """Raise InfeasibleError for the first constraint that cannot be met given earlier ones."""
    held: list[int] = []
    for j, kappa in cons.items():
        rows = prog.c[held] if held else np.zeros((0, prog.idx.size))
        try:
            raw = prog.solve_raw(-prog.c[j], rows, np.array([cons[i] for i in held]), solver=solver)
        except _Infeasible:
            break
        least = raw.fun  # min J_c_j
        if least > kappa + 1e-9 * max(1.0, abs(kappa)):
            earlier = f" given J_c{held} <= kappa" if held else ""
            if prog.restrict is not None:
                earlier += f" under the restriction {type(prog.restrict).__name__}"
            raise InfeasibleError(
                f"constraint J_c[{j}] <= {kappa!r} cannot be met{earlier}: the least "
                f"achievable J_c[{j}] is {least!r}",
                constraint=f"J_c[{j}]",
                least_value=float(least),
            )
        held.append(j)


def _stage_status(
    cmdp: TabularCMDP, pos: int, j: int, optimum: float, kj: float, on_infeasible: str
) -> tuple[bool, str]:
    """Whether lexicographic stage ``pos`` (cost ``j``) must be relaxed (its least achievable
    ``J_c[j]`` exceeds ``kappa_j``, beyond 1e-9 relative), and its name; raises
    ``InfeasibleError`` with that least value when ``on_infeasible="raise"``."""
    relaxed = optimum > kj + 1e-9 * max(1.0, abs(kj))
    name = f"stage {pos + 1} (cost {j}, {cmdp.cost_name(j)})"
    if relaxed and on_infeasible == "raise":
        raise InfeasibleError(
            f"{name}: J_c[{j}] <= {kj!r} cannot be met over the earlier stages' "
            f"feasible set; the least achievable J_c[{j}] is {optimum!r}",
            constraint=name,
            least_value=optimum,
        )
    return relaxed, name


def solve_lexicographic(
    cmdp: TabularCMDP,
    order: Sequence[int] | None = None,
    kappa: Any = None,
    slack: float = 0.0,
    restrict: Restriction = None,
    on_infeasible: str = "raise",
    *,
    solver: str | None = None,
    backend: str = "lp",
) -> LexicographicResult:
    """Definition 3 (LexiSafe-MC; Definition 1 for K = 1), solved exactly stage by stage.

    Stage ``j`` minimises ``J_c[order[j]]`` over the policies meeting every earlier stage
    (and the restriction); its feasible set is ``J_c[order[j]] <= kappa[order[j]]``. The
    last stage maximises ``J_r``.

    Args:
        order: cost indices, highest priority first; default ``range(K)``.
        kappa: thresholds ``(K,)`` indexed by cost; default the model's.
        slack: for a relaxed stage (least achievable cost above ``kappa``): ``0`` holds the
            later stages to the stage's exact optimal face (pairs with a positive reduced
            cost fixed to zero, earlier constraints with a positive multiplier made tight;
            exact by complementary slackness); ``> 0`` instead uses the threshold
            ``optimum + slack`` (the thresholded-lexicographic relaxation, J units).
            KL programs have no vertex, so there ``slack = 0`` means
            ``optimum + KL_STAGE_RTOL * c_max / (1 - gamma)``.
        on_infeasible: ``"raise"`` (``InfeasibleError`` naming the stage and its least
            achievable value) or ``"relax"``.
        backend: ``"lp"`` (the occupancy LP, this module) or ``"decomposition"`` (column
            generation, for large models; ``Support`` restrictions only): one column pool
            serves every stage, and a relaxed stage with ``slack = 0`` is held by the master
            row ``J_c <= optimum + HOLD_RTOL * c_max / (1 - gamma)``, exact on the
            mixtures up to that tolerance (:mod:`lexi_tabular.decomposition`).
    """
    if on_infeasible not in ("raise", "relax"):
        raise ValueError(f"on_infeasible: expected 'raise' or 'relax', got {on_infeasible!r}")
    if not (np.isfinite(slack) and slack >= 0):
        raise ValueError(f"slack = {slack!r}: must be finite and >= 0")
    order = tuple(range(cmdp.K)) if order is None else tuple(int(j) for j in order)
    for j in order:
        if not 0 <= j < cmdp.K:
            raise ValueError(f"order: cost index {j} does not exist (K = {cmdp.K})")
    if len(set(order)) != len(order):
        raise ValueError(f"order: {order} names a cost twice")
    kap = cmdp.kappa if kappa is None else np.asarray(kappa, dtype=np.float64).reshape(-1)
    if kap.shape != (cmdp.K,) or np.isnan(kap).any():
        raise ValueError(f"kappa: expected {cmdp.K} thresholds (not NaN), got {kap}")
    if backend == "decomposition":
        from .decomposition import solve_lexicographic_decomposition

        return solve_lexicographic_decomposition(cmdp, order, kap, slack, restrict, on_infeasible)
    if backend != "lp":
        raise ValueError(f"backend: expected 'lp' or 'decomposition', got {backend!r}")
    prog = OccupancyProgram(cmdp, restrict, warm_start=False)
    is_kl = isinstance(restrict, KLBall)
    n = prog.idx.size
    ub_idx: list[int] = []  # costs held by an inequality
    ub_rhs: list[float] = []
    eq_rows: list[np.ndarray] = []
    eq_rhs: list[float] = []
    fixed = np.zeros(n, dtype=bool)
    stages: list[StageResult] = []
    pending: list[dict[str, Any]] = []
    face_tol = FACE_RTOL * max(cmdp.c_max, cmdp.r_max, 1e-12) / (1 - cmdp.gamma)

    def _solve(f: np.ndarray) -> _Raw:
        rows = prog.c[ub_idx] if ub_idx else np.zeros((0, n))
        E = np.array(eq_rows) if eq_rows else None
        return prog.solve_raw(
            f,
            rows,
            np.array(ub_rhs),
            eq_rows=E,
            eq_rhs=np.array(eq_rhs) if eq_rows else None,
            fixed_zero=fixed if fixed.any() else None,
            solver=solver,
        )

    for pos, j in enumerate(order):
        f = -prog.c[j]
        try:
            raw = _solve(f)
        except _Infeasible:
            raise SolverError(
                f"stage {pos + 1} (cost {j}) was reported infeasible although "
                "the earlier stages were feasible",
                solver=solver,
            ) from None
        sol = prog.to_solution(raw, -1.0, ub_idx, n_face=len(eq_rows))
        _warn_status(sol)
        _verify(sol, f"J_c[{j}]", cmdp)
        optimum = sol.objective
        kj = float(kap[j])
        relaxed, name = _stage_status(cmdp, pos, j, float(optimum), kj, on_infeasible)
        mult = -np.clip(np.concatenate([sol.duals.cost[ub_idx], sol.duals.face]), 0, None)
        held_face = False
        if not relaxed:
            threshold = kj
            if np.isfinite(kj):
                ub_idx.append(j)
                ub_rhs.append(kj)
        elif slack > 0 or is_kl:
            kl_pad = KL_STAGE_RTOL * max(cmdp.c_max, 1e-12) / (1 - cmdp.gamma)
            threshold = optimum + (slack if slack > 0 else kl_pad)
            ub_idx.append(j)
            ub_rhs.append(threshold)
        else:
            # Restrict to the optimal face: complementary slackness with this stage's duals.
            threshold = optimum
            held_face = True
            rows = prog.c[ub_idx] if ub_idx else np.zeros((0, n))
            E = np.array(eq_rows) if eq_rows else None
            rc = prog.reduced_costs(f, raw, rows, E)
            fixed |= rc * prog.scale > face_tol
            tight = [i for i, lam in zip(ub_idx, -raw.y_ub, strict=True) if lam > FACE_RTOL]
            for i in tight:
                k = ub_idx.index(i)
                eq_rows.append(prog.c[i])
                eq_rhs.append(ub_rhs[k])
                ub_idx.pop(k)
                ub_rhs.pop(k)
            eq_rows.append(prog.c[j])
            eq_rhs.append(optimum)
        pending.append(
            dict(
                cost=j,
                kappa=kj,
                optimum=float(optimum),
                threshold=float(threshold),
                relaxed=bool(relaxed),
                held_on_face=held_face,
                multipliers=mult,
                solution=sol,
            )
        )
    f = prog.r
    try:
        raw = _solve(f)
    except _Infeasible:
        raise SolverError(
            "the final stage was reported infeasible although every cost stage was feasible",
            solver=solver,
        ) from None
    final = prog.to_solution(raw, 1.0, ub_idx, n_face=len(eq_rows))
    _warn_status(final)
    _verify(final, "J_r", cmdp)
    tol = 1e-7 * max(cmdp.c_max, 1e-12) / (1 - cmdp.gamma)
    for p in pending:
        j = p["cost"]
        lam = final.duals.cost[j]
        binding = bool(
            abs(final.J_c[j] - p["threshold"]) <= tol or lam > FACE_RTOL or p["held_on_face"]
        )
        stages.append(StageResult(binding=binding, **p))
    return LexicographicResult(order=order, stages=tuple(stages), solution=final)


# ---------------------------------------------------------------------------- paper's KL
def solve_kl_dataset_weighted(
    cmdp: TabularCMDP,
    pi_b: Any,
    eps_kl: float,
    *,
    state_weights: Any = None,
    constraints: Any = None,
    starts: int = 4,
    rng: Any = 0,
    maxiter: int = 300,
) -> Solution:
    """The paper's eq_2 / definition_1 KL version, solved **locally** (small models only).

    ``max_pi J_r(pi)`` s.t. ``J_c_j(pi) <= kappa_j`` and
    ``sum_s D(s) KL(pi(.|s) || pi_b(.|s)) <= eps_kl`` with fixed dataset state weights
    ``D`` (default ``d^{pi_b}``, the infinite-data limit). Not convex in occupancy space
    (module doc), so this is SLSQP over the policy table with exact values and exact
    policy gradients (``dJ/dpi(a|s) = d_s(s) Q(s, a) / (1 - gamma)``), from ``pi_b``, from
    the KLBall optimum and from ``starts - 2`` random perturbations of ``pi_b``; the best
    feasible end point is returned, with ``status = "local_optimum"`` and
    ``solver = "SLSQP (local)"``. A lower bound on the true maximum, not a certificate.
    """
    from scipy.optimize import minimize

    from .evaluation import occupancy as _occ

    pi_b = check_policy(cmdp, pi_b, "pi_b")
    eps = float(eps_kl)
    if not np.isfinite(eps) or eps < 0:
        raise ValueError(f"eps_kl = {eps_kl!r}: must be finite and >= 0")
    S, A, K = cmdp.S, cmdp.A, cmdp.K
    if S * A > 400:
        raise ValueError(
            f"solve_kl_dataset_weighted: S*A = {S * A} too large (local, dense; at most 400)"
        )
    w = (
        _occ(cmdp, pi_b).sum(axis=1)
        if state_weights is None
        else np.asarray(state_weights, dtype=np.float64)
    )
    cons = _constraints(cmdp, constraints)
    mask = pi_b > 0
    idx = np.flatnonzero(mask.reshape(-1))
    gen = np.random.default_rng(rng)

    def unpack(z):
        pi = np.zeros(S * A)
        pi[idx] = np.clip(z, 0.0, None)
        pi = pi.reshape(S, A)
        return pi / np.maximum(pi.sum(axis=1, keepdims=True), 1e-300)

    def grad(ev, Q, z):
        g = (ev.state_occupancy[:, None] * Q / (1 - cmdp.gamma)).reshape(-1)[idx]
        return g

    def J(z, which):
        pi = unpack(z)
        ev = evaluate(cmdp, pi)
        if which == "r":
            return ev.J_r, grad(ev, ev.Q_r, z)
        return ev.J_c[which], grad(ev, ev.Q_c[which], z)

    pib_f = pi_b.reshape(-1)[idx]
    w_f = w[idx // A]

    def kl(z):
        zz = np.clip(z, 1e-300, None)
        return float(np.sum(w_f * zz * np.log(zz / pib_f)))

    def kl_grad(z):
        zz = np.clip(z, 1e-300, None)
        return w_f * (np.log(zz / pib_f) + 1.0)

    G = sp.csr_matrix((np.ones(idx.size), (idx // A, np.arange(idx.size))), shape=(S, idx.size))
    nl = [
        {"type": "ineq", "fun": lambda z: eps - kl(z), "jac": lambda z: -kl_grad(z)},
        {"type": "eq", "fun": lambda z: G @ z - 1.0, "jac": lambda z: G.toarray()},
    ]
    for j, k in cons.items():
        nl.append(
            {
                "type": "ineq",
                "fun": lambda z, j=j, k=k: k - J(z, j)[0],
                "jac": lambda z, j=j: -J(z, j)[1],
            }
        )
    x0s = [pib_f.copy()]
    try:
        kb = solve_cmdp(cmdp, constraints=cons, restrict=KLBall(pi_b, eps))
        x0s.append(kb.policy.reshape(-1)[idx])
    except (InfeasibleError, SolverError):
        pass
    for _ in range(max(starts - len(x0s), 0)):
        noise = pib_f * np.exp(0.3 * gen.standard_normal(idx.size))
        x0s.append(noise / (G.T @ (G @ noise)))
    best = None
    t0 = time.perf_counter()
    for x0 in x0s:
        res = minimize(
            lambda z: -J(z, "r")[0],
            x0,
            jac=lambda z: -J(z, "r")[1],
            method="SLSQP",
            bounds=[(1e-12, 1.0)] * idx.size,
            constraints=nl,
            options={"maxiter": maxiter, "ftol": 1e-12},
        )
        pi = unpack(res.x)
        ev = evaluate(cmdp, pi)
        kl_val = float(
            np.sum(
                w[:, None]
                * np.where(
                    mask,
                    pi
                    * np.log(
                        np.where(mask, np.clip(pi, 1e-300, None), 1.0) / np.where(mask, pi_b, 1.0)
                    ),
                    0.0,
                )
            )
        )
        feas = kl_val <= eps + 1e-7 and all(ev.J_c[j] <= k + 1e-7 for j, k in cons.items())
        if feas and (best is None or ev.J_r > best[0].J_r):
            best = (ev, kl_val)
    dt = time.perf_counter() - t0
    if best is None:
        raise SolverError(
            "solve_kl_dataset_weighted: no start reached a feasible point",
            solver="SLSQP (local)",
            status="infeasible",
            tried=("SLSQP",),
        )
    ev, _ = best
    duals = Duals(cost=np.full(K, np.nan), value=np.full(S, np.nan))
    return Solution(
        policy=ev.policy,
        occupancy=ev.occupancy,
        J_r=ev.J_r,
        J_c=ev.J_c,
        objective=ev.J_r,
        duals=duals,
        status="local_optimum",
        solver="SLSQP (local)",
        solve_time=dt,
        tried=("SLSQP",),
    )
