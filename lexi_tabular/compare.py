"""How far a policy is from what it should be: its exact returns, its violation of every
threshold, and its distance to the exact lexicographic optimum (Definition 3,
``definition_3``), unrestricted and restricted to the behaviour policy's support.

The optimum is ``solve_lexicographic(cmdp, on_infeasible="relax")``: where a threshold
cannot be met, the stage is held at its least achievable cost, which is then the
reference for that cost. Every number is exact (policy evaluation on the model).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .cmdp import TabularCMDP
from .evaluation import check_policy, evaluate
from .solvers import LexicographicResult, Support, solve_lexicographic

__all__ = ["OptimumReference", "OptimumComparison", "compare_to_optimum"]


@dataclass(frozen=True, eq=False)
class OptimumReference:
    """One exact lexicographic optimum and the policy's distance to it.

    Attributes:
        name: ``"unrestricted"`` or ``"Support(pi_b)"``.
        J_r: the optimum's ``J_r``.  J_c: its ``J_c`` ``(K,)``.
        relaxed: ``(K,)`` whether the stage of each cost had to be relaxed (its threshold
            cannot be met; the optimum then holds the least achievable cost).
        reward_gap: ``J_r(optimum) - J_r(policy)`` (positive: the policy earns less).
        cost_excess: ``(K,)`` ``J_c(policy) - J_c(optimum)`` (positive: the policy pays more).
        result: the full :class:`~lexi_tabular.solvers.LexicographicResult`.
    """

    name: str
    J_r: float
    J_c: np.ndarray
    relaxed: np.ndarray
    reward_gap: float
    cost_excess: np.ndarray
    result: LexicographicResult


@dataclass(frozen=True, eq=False)
class OptimumComparison:
    """A policy's exact returns, threshold violations and gaps (``compare_to_optimum``).

    Attributes:
        J_r: the policy's ``J_r``.  J_c: its ``J_c`` ``(K,)``.  kappa: the thresholds.
        violation: ``(K,)`` ``max(0, J_c - kappa)``, in J units.
        value_scale: ``max(r_max, c_max) / (1 - gamma)``, the largest possible return, for
            reading the gaps relative to it.
        references: the optima compared against (unrestricted first).
    """

    J_r: float
    J_c: np.ndarray
    kappa: np.ndarray
    violation: np.ndarray
    value_scale: float
    references: tuple[OptimumReference, ...]

    @property
    def safe(self) -> bool:
        """Whether every cost is within its threshold (to 1e-9 of the value scale)."""
        return bool(np.all(self.violation <= 1e-9 * self.value_scale))

    def summary(self) -> str:
        """Labelled lines, one quantity each, for printing."""
        lines = [f"policy: J_r = {self.J_r:.6g}"]
        for j, (jc, k, v) in enumerate(zip(self.J_c, self.kappa, self.violation, strict=True)):
            state = "within" if v <= 1e-9 * self.value_scale else f"VIOLATED by {v:.4g}"
            lines.append(f"  cost {j}: J_c = {jc:.6g}, kappa = {k:.6g} ({state})")
        for ref in self.references:
            lines.append(
                f"exact lexicographic optimum, {ref.name}: J_r* = {ref.J_r:.6g}, "
                f"reward gap J_r* - J_r = {ref.reward_gap:.4g}"
            )
            for j, (jc, ex, rel) in enumerate(
                zip(ref.J_c, ref.cost_excess, ref.relaxed, strict=True)
            ):
                note = " (threshold unreachable: the optimum holds the least cost)" if rel else ""
                lines.append(f"  cost {j}: J_c* = {jc:.6g}, excess J_c - J_c* = {ex:.4g}{note}")
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.summary()


def _policy_array(policy: Any) -> Any:
    """``policy`` itself, or its ``.policy`` table (a solver or algorithm result)."""
    return getattr(policy, "policy", policy)


def compare_to_optimum(
    policy: Any,
    cmdp: TabularCMDP,
    *,
    pi_b: Any = None,
    kappa: Any = None,
    order: Any = None,
    backend: str = "auto",
) -> OptimumComparison:
    """The policy's exact ``J_r``, ``J_c``, violation per cost, and gap to the exact
    lexicographic optimum, unrestricted and (with ``pi_b``) restricted to ``Support(pi_b)``.

    Args:
        policy: an ``(S, A)`` policy table, or anything with a ``.policy`` table (a
            ``Solution``, ``LexiSafeResult``; ``lexi_deep.compare_to_optimum`` takes a
            trained network).
        cmdp: the model (the true one: the comparison is exact on it).
        pi_b: the behaviour policy of the data, for the support-restricted optimum.
        kappa: thresholds ``(K,)`` (default the model's).
        order: the lexicographic priority of the costs (default ``0..K-1``).
        backend: the solver backend (``solve_lexicographic``).
    """
    pi = check_policy(cmdp, _policy_array(policy), "policy")
    kap = cmdp.kappa if kappa is None else np.asarray(kappa, dtype=np.float64).reshape(-1)
    if kap.shape != (cmdp.K,):
        raise ValueError(f"kappa: expected {cmdp.K} thresholds, got shape {kap.shape}")
    ev = evaluate(cmdp, pi)
    restrictions: list[tuple[str, Any]] = [("unrestricted", None)]
    if pi_b is not None:
        restrictions.append(("Support(pi_b)", Support(pi_b=check_policy(cmdp, pi_b, "pi_b"))))
    refs = []
    for name, restrict in restrictions:
        res = solve_lexicographic(
            cmdp, order, kap, restrict=restrict, on_infeasible="relax", backend=backend
        )
        relaxed = np.zeros(cmdp.K, dtype=bool)
        for st in res.stages:
            relaxed[st.cost] = st.relaxed
        refs.append(
            OptimumReference(
                name=name,
                J_r=float(res.solution.J_r),
                J_c=np.asarray(res.solution.J_c),
                relaxed=relaxed,
                reward_gap=float(res.solution.J_r - ev.J_r),
                cost_excess=np.asarray(ev.J_c - res.solution.J_c),
                result=res,
            )
        )
    return OptimumComparison(
        J_r=float(ev.J_r),
        J_c=np.asarray(ev.J_c),
        kappa=kap,
        violation=np.clip(ev.J_c - kap, 0.0, None),
        value_scale=max(cmdp.r_max, cmdp.c_max, 1e-12) / (1.0 - cmdp.gamma),
        references=tuple(refs),
    )
