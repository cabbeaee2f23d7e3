"""Definition 3 (``definition_3``, LexiSafe-MC; ``definition_1`` for K = 1) solved exactly,
stage by stage: one stage loop over two backends.

Stage ``pos`` minimises ``J_c[order[pos]]`` over the policies meeting every earlier
stage (and the restriction); its feasible set is ``J_c[order[pos]] <= kappa[order[pos]]``.
The last stage maximises ``J_r``. A stage whose least achievable cost exceeds its
threshold is *relaxed* (``on_infeasible="relax"``) and held at its optimum for the later
stages, by the backend's own device:

* :class:`FaceStages` (the occupancy program, ``backend="lp"``): restrict the later
  stages to the stage's exact optimal face (pairs with a positive reduced cost fixed to
  zero, earlier constraints with a positive multiplier made tight; exact by complementary
  slackness). A KL (conic) program has no vertex, so there the stage is held at
  ``optimum + KL_STAGE_RTOL * c_max / (1 - gamma)``.
* :class:`KLDualStages` (a ``KLBall`` with no named ``solver``: the KL dual of
  :mod:`.kl_dual` for every stage): a relaxed stage is held at the same
  ``optimum + KL_STAGE_RTOL * c_max / (1 - gamma)`` as on the cone program. That hold is a
  thin slab: the later stages' multipliers reach 10^3-10^4 and their gap bounds are
  dominated by the rounding floor (up to ~1e-5 absolute on garnets with S = 15), so those
  solutions carry ``optimal_inaccurate`` and a warning; the cone program is no better
  there (it reported 4 of 6 fully relaxed K = 3 garnets infeasible where the dual
  finished). ``solver="CLARABEL"`` keeps the cone program (:class:`FaceStages`).
* :class:`HeldRowStages` (column generation, ``backend="decomposition"``): one column pool
  serves every stage, and a relaxed stage adds the master row
  ``sum_k w_k J_c_j(pi_k) <= optimum_j + HOLD_RTOL * c_max / (1 - gamma)``. Since the master
  ranges over *all* mixtures of deterministic policies (the whole occupancy polytope), this
  row is exactly the optimal face of that stage, up to the stated tolerance, which only
  absorbs rounding so that the earlier stage's optimal mixture stays feasible; the
  master's HiGHS feasibility tolerance (1e-10, absolute, in J units) applies on top. A
  hold moves later optima by about ``lambda * hold`` for the held row's multiplier
  ``lambda``, which is why ``HOLD_RTOL`` is 1e-12 (a looser hold moves the answer off the
  LP backend's exact face: tests/test_solvers.py). The row is not a column filter: a
  point of the face may mix columns on either side of the optimum.

With ``slack > 0`` both backends hold a relaxed stage at ``optimum + slack`` instead (the
thresholded-lexicographic relaxation, J units).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import replace
from typing import Any, Protocol

import numpy as np

from ..cmdp import TabularCMDP
from ..errors import InfeasibleError, SolverError
from .base import (
    BINDING_RTOL,
    FACE_RTOL,
    HOLD_RTOL,
    KL_STAGE_RTOL,
    KLBall,
    LexicographicResult,
    Restriction,
    Solution,
    StageResult,
    check_exact,
    choose_backend,
    exceeds,
    warn_status,
)
from .decomposition import ColumnPool
from .kl_dual import KL_DUAL, solve_kl_dual
from .program import OccupancyProgram, ProgramInfeasible

__all__ = [
    "StageBackend",
    "FaceStages",
    "HeldRowStages",
    "KLDualStages",
    "kl_stage_threshold",
    "run_stages",
    "solve_lexicographic",
]


class StageBackend(Protocol):
    """What the stage loop needs of a backend.

    ``minimise(pos, j)`` solves stage ``pos`` (minimise ``J_c[j]`` over the earlier stages'
    feasible set) and returns its solution and the multipliers of the earlier stages'
    constraints (``<= 0``, J units); ``hold(j, kappa_j, optimum, relaxed, slack)`` adds
    stage ``j``'s constraint to every later program and returns the threshold used and
    whether the stage was held on its optimal face; ``final()`` maximises ``J_r``.
    """

    def minimise(self, pos: int, j: int) -> tuple[Solution, np.ndarray]: ...

    def hold(
        self, j: int, kj: float, optimum: float, relaxed: bool, slack: float
    ) -> tuple[float, bool]: ...

    def final(self) -> Solution: ...


class FaceStages:
    """The occupancy program (LP or KL cone program) as a stage backend: relaxed stages are
    held on their exact optimal face (module doc)."""

    def __init__(self, cmdp: TabularCMDP, restrict: Restriction, solver: str | None):
        self.cmdp = cmdp
        self.solver = solver
        self.prog = OccupancyProgram(cmdp, restrict, warm_start=False)
        self.is_kl = isinstance(restrict, KLBall)
        self.n = self.prog.idx.size
        self.ub_idx: list[int] = []  # costs held by an inequality
        self.ub_rhs: list[float] = []
        self.eq_rows: list[np.ndarray] = []
        self.eq_rhs: list[float] = []
        self.fixed = np.zeros(self.n, dtype=bool)
        self.face_tol = FACE_RTOL * max(cmdp.c_max, cmdp.r_max, 1e-12) / (1 - cmdp.gamma)
        self._last: tuple[np.ndarray, Any] | None = None

    def _ub_rows(self) -> np.ndarray:
        return self.prog.c[self.ub_idx] if self.ub_idx else np.zeros((0, self.n))

    def _eq_rows(self) -> np.ndarray | None:
        return np.array(self.eq_rows) if self.eq_rows else None

    def _solve(self, f: np.ndarray, sign: float, label: str, failure: str) -> Solution:
        try:
            raw = self.prog.solve_raw(
                f,
                self._ub_rows(),
                np.array(self.ub_rhs),
                eq_rows=self._eq_rows(),
                eq_rhs=np.array(self.eq_rhs) if self.eq_rows else None,
                fixed_zero=self.fixed if self.fixed.any() else None,
                solver=self.solver,
            )
        except ProgramInfeasible:
            raise SolverError(failure, solver=self.solver) from None
        self._last = (f, raw)
        sol = self.prog.to_solution(raw, sign, self.ub_idx, n_face=len(self.eq_rows))
        warn_status(sol)
        check_exact(sol, label, max(self.cmdp.r_max, self.cmdp.c_max, 1e-12))
        return sol

    def minimise(self, pos: int, j: int) -> tuple[Solution, np.ndarray]:
        sol = self._solve(
            -self.prog.c[j],
            -1.0,
            f"J_c[{j}]",
            f"stage {pos + 1} (cost {j}) was reported infeasible although "
            "the earlier stages were feasible",
        )
        mult = -np.clip(np.concatenate([sol.duals.cost[self.ub_idx], sol.duals.face]), 0, None)
        return sol, mult

    def hold(
        self, j: int, kj: float, optimum: float, relaxed: bool, slack: float
    ) -> tuple[float, bool]:
        if not relaxed:
            if np.isfinite(kj):
                self.ub_idx.append(j)
                self.ub_rhs.append(kj)
            return kj, False
        if slack > 0 or self.is_kl:
            threshold = kl_stage_threshold(self.cmdp, optimum, slack)
            self.ub_idx.append(j)
            self.ub_rhs.append(threshold)
            return threshold, False
        # Restrict to the optimal face: complementary slackness with this stage's duals.
        f, raw = self._last
        rc = self.prog.reduced_costs(f, raw, self._ub_rows(), self._eq_rows())
        self.fixed |= rc * self.prog.scale > self.face_tol
        tight = [i for i, lam in zip(self.ub_idx, -raw.y_ub, strict=True) if lam > FACE_RTOL]
        for i in tight:
            k = self.ub_idx.index(i)
            self.eq_rows.append(self.prog.c[i])
            self.eq_rhs.append(self.ub_rhs[k])
            self.ub_idx.pop(k)
            self.ub_rhs.pop(k)
        self.eq_rows.append(self.prog.c[j])
        self.eq_rhs.append(optimum)
        return optimum, True

    def final(self) -> Solution:
        return self._solve(
            self.prog.r,
            1.0,
            "J_r",
            "the final stage was reported infeasible although every cost stage was feasible",
        )


def kl_stage_threshold(cmdp: TabularCMDP, optimum: float, slack: float) -> float:
    """Where a relaxed stage of a KL program is held: ``optimum + slack``, or with no slack
    ``optimum + KL_STAGE_RTOL * c_max / (1 - gamma)`` (no vertex, so no exact face)."""
    pad = KL_STAGE_RTOL * max(cmdp.c_max, 1e-12) / (1 - cmdp.gamma)
    return optimum + (slack if slack > 0 else pad)


class KLDualStages:
    """The KL dual (:mod:`.kl_dual`) as a stage backend for a ``KLBall``: each stage is the
    dual of its own signal under the earlier stages' rows; a relaxed stage is held at
    :func:`kl_stage_threshold`, as on the cone program."""

    def __init__(self, cmdp: TabularCMDP, ball: KLBall):
        self.cmdp = cmdp
        self.ball = ball
        self.rows: dict[int, float] = {}

    def _solve(self, maximize: Any, failure: str) -> Solution:
        try:
            return solve_kl_dual(self.cmdp, self.ball, maximize=maximize, constraints=self.rows)
        except InfeasibleError:
            raise SolverError(failure, solver=KL_DUAL) from None

    def minimise(self, pos: int, j: int) -> tuple[Solution, np.ndarray]:
        sol = self._solve(
            j,
            f"stage {pos + 1} (cost {j}) was reported infeasible although "
            "the earlier stages were feasible",
        )
        return sol, -np.clip(sol.duals.cost[list(self.rows)], 0.0, None)

    def hold(
        self, j: int, kj: float, optimum: float, relaxed: bool, slack: float
    ) -> tuple[float, bool]:
        threshold = kl_stage_threshold(self.cmdp, optimum, slack) if relaxed else kj
        if np.isfinite(threshold):
            self.rows[j] = threshold
        return threshold, False

    def final(self) -> Solution:
        return self._solve(
            "reward",
            "the final stage was reported infeasible although every cost stage was feasible",
        )


class HeldRowStages:
    """Column generation as a stage backend: relaxed stages are held by a master row at
    ``optimum + HOLD_RTOL * c_max / (1 - gamma)`` (module doc)."""

    def __init__(
        self,
        cmdp: TabularCMDP,
        restrict: Restriction,
        *,
        tol: float = 1e-10,
        max_rounds: int = 500,
        pool: ColumnPool | None = None,
    ):
        """``pool``: a :class:`ColumnPool` of ``cmdp`` to use (its own restriction and
        options, e.g. ``smoothing``), else a new one with ``tol`` and ``max_rounds``."""
        if pool is not None and pool.cmdp is not cmdp:
            raise ValueError("pool: built for another model")
        self.cmdp = cmdp
        self.pool = (
            pool if pool is not None else ColumnPool(cmdp, restrict, tol=tol, max_rounds=max_rounds)
        )
        self.rows: list[tuple[int, float]] = []

    def _solve(self, maximize: Any) -> tuple[Solution, dict[str, Any]]:
        t0 = time.perf_counter()
        out = self.pool.solve(maximize, self.rows)
        return self.pool.solution(out, [i for i, _ in self.rows], t0), out

    def minimise(self, pos: int, j: int) -> tuple[Solution, np.ndarray]:
        sol, out = self._solve(j)
        return sol, -np.asarray(out["lam"], dtype=np.float64)

    def hold(
        self, j: int, kj: float, optimum: float, relaxed: bool, slack: float
    ) -> tuple[float, bool]:
        hold = HOLD_RTOL * max(self.cmdp.c_max, 1e-12) / (1.0 - self.cmdp.gamma)
        threshold = kj if not relaxed else optimum + (slack if slack > 0 else hold)
        if np.isfinite(threshold):
            self.rows.append((j, threshold))
        return threshold, relaxed and slack == 0

    def final(self) -> Solution:
        final, _ = self._solve("reward")
        return replace(final, info={**final.info, "rounds_total": self.pool.rounds})


def stage_status(
    cmdp: TabularCMDP, pos: int, j: int, optimum: float, kj: float, on_infeasible: str
) -> tuple[bool, str]:
    """Whether lexicographic stage ``pos`` (cost ``j``) must be relaxed (its least achievable
    ``J_c[j]`` exceeds ``kappa_j``, :func:`~.base.exceeds`), and its name; raises
    ``InfeasibleError`` with that least value when ``on_infeasible="raise"``."""
    relaxed = exceeds(optimum, kj)
    named = f", {cmdp.cost_names[j]}" if cmdp.cost_names is not None else ""
    name = f"stage {pos + 1} (cost {j}{named})"
    if relaxed and on_infeasible == "raise":
        raise InfeasibleError(
            f"{name}: J_c[{j}] <= {kj!r} cannot be met over the earlier stages' "
            f"feasible set; the least achievable J_c[{j}] is {optimum!r}",
            constraint=name,
            least_value=optimum,
        )
    return relaxed, name


def run_stages(
    cmdp: TabularCMDP,
    backend: StageBackend,
    order: tuple[int, ...],
    kap: np.ndarray,
    slack: float,
    on_infeasible: str,
) -> LexicographicResult:
    """The stage loop of Definition 3 over ``backend`` (arguments validated by
    :func:`solve_lexicographic`)."""
    pending: list[dict[str, Any]] = []
    for pos, j in enumerate(order):
        sol, mult = backend.minimise(pos, j)
        optimum = float(sol.objective)
        kj = float(kap[j])
        relaxed, _ = stage_status(cmdp, pos, j, optimum, kj, on_infeasible)
        threshold, held = backend.hold(j, kj, optimum, relaxed, slack)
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
    final = backend.final()
    tol = BINDING_RTOL * max(cmdp.c_max, 1e-12) / (1 - cmdp.gamma)
    stages = tuple(
        StageResult(
            binding=bool(
                abs(final.J_c[p["cost"]] - p["threshold"]) <= tol
                or final.duals.cost[p["cost"]] > FACE_RTOL
                or p["held_on_face"]
            ),
            **p,
        )
        for p in pending
    )
    return LexicographicResult(order=order, stages=stages, solution=final)


def solve_lexicographic(
    cmdp: TabularCMDP,
    order: Sequence[int] | None = None,
    kappa: Any = None,
    slack: float = 0.0,
    restrict: Restriction = None,
    on_infeasible: str = "raise",
    *,
    solver: str | None = None,
    backend: str = "auto",
) -> LexicographicResult:
    """Definition 3 (LexiSafe-MC; Definition 1 for K = 1), solved exactly stage by stage.

    Stage ``j`` minimises ``J_c[order[j]]`` over the policies meeting every earlier stage
    (and the restriction); its feasible set is ``J_c[order[j]] <= kappa[order[j]]``. The
    last stage maximises ``J_r``.

    Args:
        order: cost indices, highest priority first; default ``range(K)``.
        kappa: thresholds ``(K,)`` indexed by cost; default the model's.
        slack: for a relaxed stage (least achievable cost above ``kappa``): ``0`` holds the
            later stages to the stage's optimal face (module doc: exact for the LP backend,
            up to ``HOLD_RTOL`` for column generation, ``KL_STAGE_RTOL`` for KL programs);
            ``> 0`` instead uses the threshold ``optimum + slack`` (the
            thresholded-lexicographic relaxation, J units).
        on_infeasible: ``"raise"`` (``InfeasibleError`` naming the stage and its least
            achievable value) or ``"relax"``.
        solver: the LP / cone solver (``solve_cmdp``), for ``backend="lp"``; with a
            ``KLBall`` and no solver, every stage goes to the KL dual
            (:class:`KLDualStages`), with ``"CLARABEL"`` to the cone program.
        backend: ``"auto"`` (:func:`~.base.choose_backend`; logged), ``"lp"`` (the
            occupancy program, :class:`FaceStages`) or ``"decomposition"`` (column
            generation, for large models; ``Support`` restrictions only;
            :class:`HeldRowStages`).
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
    if choose_backend(backend, cmdp, restrict, solver=solver) == "decomposition":
        stages: StageBackend = HeldRowStages(cmdp, restrict)
    elif isinstance(restrict, KLBall) and (solver is None or solver.upper() == KL_DUAL.upper()):
        stages = KLDualStages(cmdp, restrict)
    else:
        stages = FaceStages(cmdp, restrict, solver)
    return run_stages(cmdp, stages, order, kap, slack, on_infeasible)
