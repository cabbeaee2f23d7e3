"""Garnet CMDPs: random sparse transition graphs, the standard offline-RL testbed."""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from ..cmdp import SPARSE_ABOVE, TabularCMDP
from ..rng import as_rng, seed_of

__all__ = ["garnet"]


def garnet(
    S: int,
    A: int,
    branching: int,
    K: int = 1,
    gamma: float = 0.95,
    *,
    rng: Any,
    sparse: bool | None = None,
    kappa: Any = None,
    d0: str = "uniform",
    reward_density: float = 1.0,
) -> TabularCMDP:
    """A Garnet CMDP: each ``(s, a)`` moves to ``branching`` distinct random next states with
    Dirichlet(1) probabilities; rewards and costs are i.i.d. uniform on [0, 1].

    Args:
        S, A: numbers of states and actions.  branching: next states per pair (<= S).
        K: number of costs.  gamma: discount.  rng: generator or seed.
        sparse: hold ``P`` as CSR ``(S*A, S)``; default when ``S > SPARSE_ABOVE``.
        kappa: thresholds ``(K,)``; default none (``+inf``).
        d0: ``"uniform"`` or ``"single"`` (all mass on state 0).
        reward_density: fraction of pairs with a nonzero reward (the rest get 0).

    Vectorised: no Python loop over states or pairs.
    """
    if not (1 <= branching <= S):
        raise ValueError(f"branching = {branching}: must lie in [1, S = {S}]")
    if K < 0:
        raise ValueError(f"K = {K}: must be >= 0")
    if not 0.0 <= reward_density <= 1.0:
        raise ValueError(f"reward_density = {reward_density}: must lie in [0, 1]")
    g = as_rng(rng)
    n = S * A
    # Distinct next states per row: sample with replacement, then resolve collisions by
    # a random permutation trick for small S, or by rejection for large S.
    if branching * 4 >= S:
        cols = np.argsort(g.random((n, S)), axis=1)[:, :branching]
    else:
        cols = g.integers(0, S, size=(n, branching))
        for _ in range(100):
            srt = np.sort(cols, axis=1)
            dup = (srt[:, 1:] == srt[:, :-1]).any(axis=1)
            if not dup.any():
                break
            cols[dup] = g.integers(0, S, size=(int(dup.sum()), branching))
    probs = g.dirichlet(np.ones(branching), size=n)
    if sparse is None:
        sparse = S > SPARSE_ABOVE
    rows = np.repeat(np.arange(n), branching)
    P = sp.csr_matrix((probs.ravel(), (rows, cols.ravel())), shape=(n, S))
    if not sparse:
        P = P.toarray().reshape(S, A, S)
    r = g.random((S, A))
    if reward_density < 1.0:
        r = r * (g.random((S, A)) < reward_density)
    c = g.random((K, S, A))
    if d0 == "uniform":
        d0_arr = np.full(S, 1.0 / S)
    elif d0 == "single":
        d0_arr = np.zeros(S)
        d0_arr[0] = 1.0
    else:
        raise ValueError(f"d0 = {d0!r}: expected 'uniform' or 'single'")
    info = {
        "generator": "garnet",
        "params": {
            "S": S,
            "A": A,
            "branching": branching,
            "K": K,
            "gamma": gamma,
            "sparse": bool(sparse),
            "d0": d0,
            "reward_density": reward_density,
        },
        "seed": seed_of(rng),
    }
    return TabularCMDP(
        P=P, r=r, c=c, gamma=gamma, d0=d0_arr, kappa=kappa, r_bound=1.0, c_bound=1.0, info=info
    )
