"""``solve_cmdp``: the optimum of the CMDP occupancy program (eq_2 with its restriction),
by either backend."""

from __future__ import annotations

from typing import Any

from ..cmdp import TabularCMDP
from .base import KLBall, Restriction, Solution, choose_backend, parse_constraints
from .decomposition import solve_cmdp_decomposition
from .kl_dual import KL_DUAL, solve_kl_dual
from .program import OccupancyProgram, solve_lp

__all__ = ["solve_cmdp"]


def solve_cmdp(
    cmdp: TabularCMDP,
    *,
    maximize: Any = "reward",
    constraints: Any = None,
    restrict: Restriction = None,
    solver: str | None = None,
    backend: str = "auto",
    program: OccupancyProgram | None = None,
) -> Solution:
    """The optimum of the CMDP occupancy program (package doc; eq_2 with its restriction).

    Args:
        cmdp: the model.
        maximize: ``"reward"`` (maximise ``J_r``), a cost index ``j`` (*minimise*
            ``J_c_j``), or an ``(S, A)`` signal to maximise.
        constraints: ``None`` (the model's ``kappa``), a mapping ``{j: kappa_j}``, or a
            ``(K,)`` array; ``inf`` thresholds are no constraint.
        restrict: ``None``, :class:`Support` or :class:`KLBall`.
        solver: ``"HIGHS"`` (LP default) or ``"CLARABEL"``. For a ``KLBall``: ``None`` or
            ``"KL dual"`` (the default: the Lagrangian dual, :mod:`.kl_dual`, with the
            Clarabel cone program as its fallback), or the cone program itself,
            ``"CLARABEL"``, ``"CVXPY:CLARABEL"`` or ``"SCS"``. The LP solvers fall back to
            the other one.
        backend: ``"auto"`` (:func:`~.base.choose_backend`: column generation for large
            sparse models, else the LP; logged), ``"lp"`` (the occupancy program,
            :mod:`.program`) or ``"decomposition"`` (column generation over deterministic
            policies, :mod:`.decomposition`).
        program: a prebuilt :class:`OccupancyProgram` for ``cmdp`` and ``restrict`` (sweeps;
            its restriction is used; a KL program given here is solved as the cone program),
            or for ``backend="decomposition"`` a
            :class:`~.decomposition.ColumnPool` whose columns are reused.

    Raises:
        InfeasibleError: names the first constraint (by cost index) whose least achievable
            value, given the restriction and the lower-indexed constraints, exceeds kappa.
        SolverError: after the fallback solver also failed.
    """
    cons = parse_constraints(cmdp, constraints)
    if choose_backend(backend, cmdp, restrict, program, solver) == "decomposition":
        return solve_cmdp_decomposition(
            cmdp, maximize=maximize, constraints=cons, restrict=restrict, pool=program
        )
    kl_dual = solver is None or solver.upper() == KL_DUAL.upper()
    if program is None and isinstance(restrict, KLBall) and kl_dual:
        return solve_kl_dual(cmdp, restrict, maximize=maximize, constraints=cons)
    if solver is not None and solver.upper() == KL_DUAL.upper():
        raise ValueError(f"solver={KL_DUAL!r} needs restrict=KLBall(...) and no program")
    prog = program if program is not None else OccupancyProgram(cmdp, restrict, warm_start=False)
    if prog.cmdp is not cmdp:
        raise ValueError("program: built for another model")
    return solve_lp(prog, maximize, cons, solver=solver)
