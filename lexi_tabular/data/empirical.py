"""The empirical (maximum-likelihood) model of an offline dataset."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..cmdp import SPARSE_ABOVE, TabularCMDP

__all__ = ["EmpiricalModel"]


@dataclass(frozen=True, eq=False)
class EmpiricalModel:
    """The maximum-likelihood tabular model of a dataset.

    Attributes:
        counts: ``n(s, a)`` ``(S, A)``.  next_counts: ``n(s, a, s')`` CSR ``(S*A, S)``.
        r_hat, c_hat: empirical mean reward ``(S, A)`` and costs ``(K, S, A)``; 0 where unseen.
        d0_hat: empirical start-state distribution (``initial_states`` if the dataset has
            them, else the states at episode starts).
        gamma: the discount recorded in the dataset (NaN if unknown).
    """

    counts: np.ndarray
    next_counts: Any
    r_hat: np.ndarray
    c_hat: np.ndarray
    d0_hat: np.ndarray
    gamma: float

    @property
    def S(self) -> int:
        """Number of states."""
        return self.counts.shape[0]

    @property
    def A(self) -> int:
        """Number of actions."""
        return self.counts.shape[1]

    @property
    def unseen(self) -> np.ndarray:
        """Boolean ``(S, A)``: pairs with no transition in the data."""
        return self.counts == 0

    @property
    def state_counts(self) -> np.ndarray:
        """``n(s) = sum_a n(s, a)`` ``(S,)``."""
        return self.counts.sum(axis=1)

    @property
    def state_distribution(self) -> np.ndarray:
        """The empirical state law of ``D``: ``n(s) / N`` ``(S,)``."""
        return self.state_counts / self.counts.sum()

    @property
    def pi_b_hat(self) -> np.ndarray:
        """Empirical behaviour policy ``n(s, a) / n(s)``; uniform at states never seen."""
        n_s = self.state_counts[:, None]
        with np.errstate(invalid="ignore", divide="ignore"):
            pi = np.where(n_s > 0, self.counts / n_s, 1.0 / self.A)
        return pi

    def P_hat(self, *, sparse: bool | None = None):
        """``n(s, a, s') / n(s, a)``, with a self-loop ``P(s|s, a) = 1`` at unseen pairs.

        Dense ``(S, A, S)`` unless ``sparse`` (default: ``S > SPARSE_ABOVE``), then CSR.
        """
        S, A = self.S, self.A
        n = self.counts.reshape(-1)
        inv = np.where(n > 0, 1.0 / np.where(n > 0, n, 1.0), 0.0)
        P = sp.diags(inv) @ self.next_counts
        unseen = np.flatnonzero(n == 0)
        loops = sp.csr_matrix((np.ones(unseen.size), (unseen, unseen // A)), shape=(S * A, S))
        P = (P + loops).tocsr()
        if sparse is None:
            sparse = S > SPARSE_ABOVE
        return P if sparse else P.toarray().reshape(S, A, S)

    def to_cmdp(
        self,
        *,
        unseen: str = "pessimistic",
        gamma: float | None = None,
        d0: np.ndarray | None = None,
        kappa: Any = None,
        r_bound: float | None = None,
        c_bound: float | None = None,
        sparse: bool | None = None,
    ) -> TabularCMDP:
        """The empirical CMDP.

        Unseen pairs (no data) become self-loops; with ``unseen="pessimistic"`` (default) they
        get reward 0 and cost ``c_bound`` (default: the largest observed cost, at least 1)
        on every cost, so a planner never prefers them; with ``unseen="zero"`` reward and
        costs are 0 (the raw ML estimates). ``d0`` defaults to ``d0_hat``; ``gamma`` to the
        dataset's.
        """
        if unseen not in ("pessimistic", "zero"):
            raise ValueError(f"unseen = {unseen!r}: expected 'pessimistic' or 'zero'")
        g = self.gamma if gamma is None else float(gamma)
        if not np.isfinite(g):
            raise ValueError("gamma: the dataset does not record it; pass gamma=")
        c = self.c_hat.copy()
        if c_bound is None:
            c_bound = max(1.0, float(c.max(initial=0.0)))
        if r_bound is None:
            r_bound = max(1.0, float(self.r_hat.max(initial=0.0)))
        if unseen == "pessimistic":
            c[:, self.unseen] = c_bound
        return TabularCMDP(
            P=self.P_hat(sparse=sparse),
            r=self.r_hat,
            c=c,
            gamma=g,
            d0=self.d0_hat if d0 is None else d0,
            kappa=kappa,
            r_bound=r_bound,
            c_bound=c_bound,
            info={"generator": "empirical", "params": {"unseen": unseen}},
        )
