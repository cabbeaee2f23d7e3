"""Advantage-weighted extraction on tabular policies: the weighted-likelihood objective
``E_{(s,a)~D}[m(s,a) log pi(a|s)]``, its closed-form maximiser and its exact gradient in the
logits ``theta (S, A)``, ``pi = softmax(theta)``."""

from __future__ import annotations

import numpy as np

__all__ = ["softmax", "awr_policy", "weighted_loglik", "weighted_loglik_grad"]


def softmax(theta: np.ndarray) -> np.ndarray:
    """The tabular policy ``pi = softmax(theta)`` row by row, ``(S, A)``."""
    z = theta - theta.max(axis=1, keepdims=True)
    p = np.exp(z)
    return p / p.sum(axis=1, keepdims=True)


def awr_policy(pi_b: np.ndarray, sign: float, log_abs: np.ndarray) -> np.ndarray:
    """Closed-form maximiser of ``sum_a pi_b(a|s) m(s,a) log pi(a|s)`` per state.

    For ``m = exp(log_abs) > 0`` it is ``pi(a|s) ∝ pi_b(a|s) m(s, a)`` (computed in the log
    domain, so large ``beta`` does not overflow). For a negative weight (``sign < 0``) the
    objective is unbounded above (send ``pi(a|s) -> 0`` on a data action) and there is no
    maximiser: ``ValueError``.
    """
    if sign < 0:
        raise ValueError(
            "awr_policy: the weight is negative, so E_D[m log pi] is unbounded above and has no "
            "argmax (the printed pi_perf of label lambda_update, or a printed loss used as an "
            "argmax); use policy_step='gradient' to follow the printed loss instead"
        )
    pi_b = np.asarray(pi_b, dtype=np.float64)
    with np.errstate(divide="ignore"):
        z = np.log(pi_b) + log_abs
    z = z - z.max(axis=1, keepdims=True)
    p = np.exp(z)
    return p / p.sum(axis=1, keepdims=True)


def weighted_loglik(pi: np.ndarray, d_sa: np.ndarray, sign: float, log_abs: np.ndarray) -> float:
    """``E_{(s,a)~D}[m log pi] = sum_{s,a} d_sa m log pi`` (terms with ``d_sa = 0`` skipped)."""
    m = sign * np.exp(log_abs)
    mask = d_sa > 0
    with np.errstate(divide="ignore"):
        return float(np.sum(d_sa[mask] * m[mask] * np.log(pi[mask])))


def weighted_loglik_grad(
    theta: np.ndarray, d_sa: np.ndarray, sign: float, log_abs: np.ndarray
) -> np.ndarray:
    """Gradient in the logits of ``sum d_sa m log softmax(theta)``:
    ``d_sa m - (sum_a d_sa m) pi``."""
    pi = softmax(theta)
    g = d_sa * (sign * np.exp(log_abs))
    return g - g.sum(axis=1, keepdims=True) * pi
