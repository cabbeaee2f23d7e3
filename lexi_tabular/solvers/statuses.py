"""Every solver status, mapped once per backend to one of four outcomes.

cvxpy does not raise on infeasibility, and neither do HiGHS nor Clarabel: each reports a
status in its own vocabulary (scipy's integer codes, highspy's enum, Clarabel's names,
cvxpy's strings). Each table below maps one vocabulary to:

* ``OPTIMAL``: a result;
* ``INACCURATE``: a result that carries a :class:`~.base.SolverInaccurateWarning`;
* ``INFEASIBLE``: the program has no feasible point (an ``InfeasibleError`` after diagnosis);
* ``FAILED``: anything else (one fallback solver, then ``SolverError``).

A status missing from a table is ``FAILED``.
"""

from __future__ import annotations

from typing import Any

import highspy

__all__ = [
    "OPTIMAL",
    "INACCURATE",
    "INFEASIBLE",
    "FAILED",
    "LINPROG",
    "CLARABEL",
    "CVXPY",
    "HIGHSPY",
    "outcome",
]

OPTIMAL = "optimal"
INACCURATE = "optimal_inaccurate"
INFEASIBLE = "infeasible"
FAILED = "failed"

#: ``scipy.optimize.linprog`` (HiGHS) ``res.status``.
LINPROG: dict[Any, str] = {
    0: OPTIMAL,
    1: FAILED,  # iteration or time limit
    2: INFEASIBLE,
    3: FAILED,  # unbounded
    4: FAILED,  # numerical difficulties
}

#: highspy's ``Highs.getModelStatus()``.
HIGHSPY: dict[Any, str] = {
    highspy.HighsModelStatus.kOptimal: OPTIMAL,
    highspy.HighsModelStatus.kInfeasible: INFEASIBLE,
}

#: Clarabel's ``str(solution.status)``.
CLARABEL: dict[Any, str] = {
    "Solved": OPTIMAL,
    "AlmostSolved": INACCURATE,
    "PrimalInfeasible": INFEASIBLE,
    "AlmostPrimalInfeasible": INFEASIBLE,
}

#: cvxpy's ``problem.status`` (the values of ``cvxpy.OPTIMAL`` etc.).
CVXPY: dict[Any, str] = {
    "optimal": OPTIMAL,
    "optimal_inaccurate": INACCURATE,
    "infeasible": INFEASIBLE,
    "infeasible_inaccurate": INFEASIBLE,
}


def outcome(table: dict[Any, str], status: Any) -> str:
    """``table[status]``, or ``FAILED`` for a status the table does not name."""
    return table.get(status, FAILED)
