"""The baselines run exactly on a tabular model: IQL on the reward, the flat (weighted-cost)
IQL ablation, BC-All and BC-Safe."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..cmdp import TabularCMDP
from ..errors import InvalidDatasetError
from .awr import awr_policy
from .iql import tabular_iql

__all__ = [
    "iql_policy",
    "weighted_iql_policy",
    "bc_policy",
    "bc_safe_policy",
    "episode_cost_returns",
]


def iql_policy(
    model: TabularCMDP, pi_b: np.ndarray, *, xi: float = 0.7, beta_r: float = 1.0
) -> np.ndarray:
    """IQL on the reward alone: ``pi ∝ pi_b exp(beta_r A^r)`` with the exact IQL critic."""
    critic = tabular_iql(model, pi_b, xi=xi)
    return awr_policy(pi_b, 1.0, beta_r * critic.A)


def weighted_iql_policy(
    model: TabularCMDP,
    pi_b: np.ndarray,
    w: Any,
    *,
    xi: float = 0.7,
    beta: float = 1.0,
) -> np.ndarray:
    """The flat ablation: IQL on ``r - sum_j w_j c_j`` and ``pi ∝ pi_b exp(beta A)``."""
    w = np.broadcast_to(np.asarray(w, dtype=np.float64), (model.K,))
    nu = model.r - np.einsum("k,ksa->sa", w, model.c)
    critic = tabular_iql(model, pi_b, nu=nu, xi=xi)
    return awr_policy(pi_b, 1.0, beta * critic.A)


def bc_policy(dataset: Any) -> np.ndarray:
    """BC-All: the maximum-likelihood tabular policy ``n(s, a) / n(s)`` (uniform where unseen)."""
    return dataset.empirical_model().pi_b_hat


def episode_cost_returns(
    dataset: Any, *, gamma: float | None = None, discounted: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Per-episode cost returns ``(n_episodes, K)`` and each row's episode index ``(N,)``.

    An episode is a run of rows from an episode start (``OfflineDataset.episode_starts``);
    its return is ``sum_t gamma^t c_t`` from its first row (``discounted``), else
    ``sum_t c_t``.
    """
    starts = dataset.episode_starts()
    N = len(dataset)
    ep = np.zeros(N, dtype=np.int64)
    ep[starts[1:]] = 1
    ep = np.cumsum(ep)
    t = np.arange(N) - starts[ep]
    if discounted:
        g = dataset.metadata.get("gamma") if gamma is None else gamma
        if g is None:
            raise InvalidDatasetError("metadata: no 'gamma' recorded; pass gamma=")
        disc = float(g) ** t
    else:
        disc = np.ones(N)
    C = dataset.cost_matrix * disc[:, None]
    ret = np.stack(
        [np.bincount(ep, weights=C[:, j], minlength=starts.size) for j in range(C.shape[1])], axis=1
    )
    return ret, ep


def bc_safe_policy(
    dataset: Any,
    kappa: Any,
    *,
    gamma: float | None = None,
    discounted: bool = True,
) -> np.ndarray:
    """BC-Safe: BC on the episodes whose cost return is within ``kappa`` for every cost.

    The returns are discounted from each episode's first row by default, the units of
    ``kappa`` on ``J_c`` (DSRL filters on the undiscounted episode cost: ``discounted=False``).
    Episodes cut by ``timeouts`` count with the part observed. States never visited by a
    kept episode get the uniform policy. ``ValueError`` if no episode is safe.
    """
    ret, ep = episode_cost_returns(dataset, gamma=gamma, discounted=discounted)
    kappa = np.broadcast_to(np.asarray(kappa, dtype=np.float64), (ret.shape[1],))
    safe = (ret <= kappa).all(axis=1)
    if not safe.any():
        raise ValueError(f"bc_safe_policy: no episode has cost return within kappa = {kappa}")
    keep = safe[ep]
    S, A = dataset.n_states, dataset.n_actions
    counts = np.bincount(dataset.states[keep] * A + dataset.actions[keep], minlength=S * A)
    counts = counts.reshape(S, A).astype(np.float64)
    n_s = counts.sum(axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n_s > 0, counts / n_s, 1.0 / A)
