"""Behaviour policies: uniform, mixtures, safe/unsafe mixtures, and a policy with a chosen
concentrability against a target."""

from __future__ import annotations

import math

import numpy as np
import scipy.optimize as sopt

from ..cmdp import TabularCMDP
from ..evaluation import check_policy, concentrability, value_iteration

__all__ = [
    "uniform_behaviour",
    "mixture",
    "epsilon_mixture",
    "safe_unsafe_behaviour",
    "behaviour_with_concentrability",
]


def uniform_behaviour(cmdp: TabularCMDP) -> np.ndarray:
    """The uniform behaviour policy ``(S, A)``."""
    return np.full((cmdp.S, cmdp.A), 1.0 / cmdp.A)


def mixture(pi_1: np.ndarray, pi_2: np.ndarray, w: float) -> np.ndarray:
    """``(1 - w) pi_1 + w pi_2`` for ``w`` in ``[0, 1]`` (a per-state mixture of action laws)."""
    if not 0.0 <= w <= 1.0:
        raise ValueError(f"w = {w}: must lie in [0, 1]")
    pi_1 = np.asarray(pi_1, dtype=np.float64)
    pi_2 = np.asarray(pi_2, dtype=np.float64)
    if pi_1.shape != pi_2.shape:
        raise ValueError(f"pi_1 {pi_1.shape} and pi_2 {pi_2.shape}: shapes differ")
    return (1.0 - w) * pi_1 + w * pi_2


def epsilon_mixture(pi: np.ndarray, eps: float) -> np.ndarray:
    """``(1 - eps) pi + eps * uniform``: full action support for any ``eps > 0``."""
    pi = np.asarray(pi, dtype=np.float64)
    return mixture(pi, np.full_like(pi, 1.0 / pi.shape[1]), eps)


def safe_unsafe_behaviour(
    cmdp: TabularCMDP, w_unsafe: float, *, cost_index: int = 0, eps: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A mixture of a safe and an unsafe policy: ``(pi_b, pi_safe, pi_unsafe)``.

    ``pi_safe`` minimises ``J_c`` of cost ``cost_index`` (value iteration on that cost);
    ``pi_unsafe`` maximises ``J_r`` ignoring every cost. Both are deterministic;
    ``pi_b = epsilon_mixture(mixture(pi_safe, pi_unsafe, w_unsafe), eps)``.
    """
    if not 0 <= cost_index < cmdp.K:
        raise ValueError(f"cost_index = {cost_index}: the model has K = {cmdp.K} costs")
    _, pi_safe = value_iteration(cmdp, cost_index, maximize=False)
    _, pi_unsafe = value_iteration(cmdp, None, maximize=True)
    return epsilon_mixture(mixture(pi_safe, pi_unsafe, w_unsafe), eps), pi_safe, pi_unsafe


def _anti_policy(target: np.ndarray) -> np.ndarray:
    """Uniform over ``argmin_a target(a|s)`` in each state (the actions target likes least)."""
    low = target <= target.min(axis=1, keepdims=True) + 1e-15
    return low / low.sum(axis=1, keepdims=True)


def behaviour_with_concentrability(
    cmdp: TabularCMDP,
    target_pi: np.ndarray,
    C: float,
    *,
    other: np.ndarray | None = None,
    rtol: float = 1e-6,
) -> tuple[np.ndarray, float]:
    """A behaviour policy ``pi_b`` with ``concentrability(cmdp, target_pi, pi_b) = C``.

    Construction: ``pi_b(w) = (1 - w) target_pi + w other`` with ``other`` uniform over
    ``argmin_a target_pi(a|s)`` in each state (default), and ``w`` found by Brent's method on
    ``log C(w) - log C`` in the variable ``u = -log(1 - w)`` (``C(w)`` grows like
    ``1/(1-w)``), where ``C(w)`` is computed exactly by ``evaluation.concentrability``
    (assumption_1, the max ratio). ``C(0) = 1``; for ``w < 1`` the support of
    ``d^{pi_b}`` contains that of ``d^{target}``, so ``C(w)`` is finite and continuous, and
    it tends to infinity as ``w -> 1`` whenever ``target_pi`` is not uniform at some state
    it reaches (then ``other`` gives zero probability to an action ``target_pi`` uses).

    Limits: ``C < 1`` is impossible (both occupancies sum to 1); if ``target_pi`` is uniform
    at every state it reaches, only ``C`` up to ``C(w -> 1)`` is reachable and a larger
    request raises ``ValueError`` naming the largest value; ``C(w)`` need not be monotone,
    so the ``w`` returned is a root, not necessarily the only one.

    Returns:
        ``(pi_b, w)``.
    """
    target = check_policy(cmdp, target_pi, "target_pi")
    C = float(C)
    if not (C >= 1.0 and np.isfinite(C)):
        raise ValueError(f"C = {C}: concentrability is >= 1 and finite")
    other = _anti_policy(target) if other is None else check_policy(cmdp, other, "other")
    if C == 1.0:
        return target.copy(), 0.0

    def pi_of(u: float) -> np.ndarray:
        w = -math.expm1(-u)
        return mixture(target, other, w)

    def g(u: float) -> float:
        return math.log(concentrability(cmdp, target, pi_of(u))) - math.log(C)

    u_hi = max(1.0, math.log(C))
    while g(u_hi) < 0.0:
        if u_hi > 36.0:
            best = concentrability(cmdp, target, pi_of(u_hi))
            raise ValueError(
                f"C = {C}: this construction reaches at most about {best:.6g} for this target "
                "(target_pi is uniform, or nearly so, where it goes); pass another `other`"
            )
        u_hi *= 2.0
    u = sopt.brentq(g, 0.0, u_hi, xtol=1e-14, rtol=1e-14, maxiter=200)
    pi_b = pi_of(u)
    got = concentrability(cmdp, target, pi_b)
    if abs(got / C - 1.0) > rtol:
        raise ValueError(f"C = {C}: root finding stopped at C = {got} (rtol {rtol})")
    return pi_b, float(-math.expm1(-u))
