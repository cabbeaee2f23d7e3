"""Hypothesis strategies for CMDPs, policies and value functions, in one place and tested
(``tests/test_strategies.py``).

Every strategy builds valid objects by construction (no ``assume``), takes keyword-only
bounds, and shrinks towards small, simple instances (few states, deterministic rows).
Imported by ``tests/`` and ``proofs_check/``; needs the ``dev`` extra (hypothesis).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from .cmdp import TabularCMDP

__all__ = [
    "stochastic_matrices",
    "policies",
    "deterministic_policies",
    "q_functions",
    "cmdps",
    "cmdp_with_policy",
    "cmdp_with_policies",
]

_unit = st.floats(0.0, 1.0, allow_nan=False, allow_infinity=False, width=64)


@st.composite
def stochastic_matrices(
    draw, rows: int, cols: int, *, allow_zeros: bool = True, min_positive: float = 0.0
) -> np.ndarray:
    """A ``(rows, cols)`` row-stochastic matrix.

    Each row is a normalised vector of weights in [0, 1]; one drawn entry per row is forced
    to weight >= 1/2 so no row is empty. With ``allow_zeros`` some entries are exactly 0
    (sparse supports); ``min_positive`` > 0 adds that floor to every weight instead.
    """
    w = draw(hnp.arrays(np.float64, (rows, cols), elements=_unit))
    if not allow_zeros or min_positive > 0:
        w = w + max(min_positive, 1e-3)
    else:
        # Exact zeros are common in MDPs: drop small weights.
        w = np.where(w < 0.25, 0.0, w)
    pivot = draw(hnp.arrays(np.int64, (rows,), elements=st.integers(0, cols - 1)))
    w[np.arange(rows), pivot] = np.maximum(w[np.arange(rows), pivot], 0.5)
    return w / w.sum(axis=1, keepdims=True)


@st.composite
def policies(
    draw, S: int, A: int, *, allow_zeros: bool = True, min_prob: float = 0.0
) -> np.ndarray:
    """A stochastic policy ``(S, A)``; with ``min_prob > 0`` every action has at least it."""
    pi = draw(stochastic_matrices(S, A, allow_zeros=allow_zeros and min_prob == 0))
    if min_prob > 0:
        if min_prob * A > 1:
            raise ValueError(f"min_prob = {min_prob} is infeasible for A = {A}")
        pi = (1 - min_prob * A) * pi + min_prob
    return pi


@st.composite
def deterministic_policies(draw, S: int, A: int) -> np.ndarray:
    """A deterministic policy ``(S, A)`` (one-hot rows)."""
    a = draw(hnp.arrays(np.int64, (S,), elements=st.integers(0, A - 1)))
    pi = np.zeros((S, A))
    pi[np.arange(S), a] = 1.0
    return pi


def q_functions(S: int, A: int, *, bound: float = 10.0) -> st.SearchStrategy[np.ndarray]:
    """An arbitrary ``(S, A)`` array with entries in ``[-bound, bound]`` (a candidate Q-hat)."""
    return hnp.arrays(
        np.float64,
        (S, A),
        elements=st.floats(-bound, bound, allow_nan=False, allow_infinity=False, width=64),
    )


@st.composite
def cmdps(
    draw,
    *,
    min_S: int = 1,
    max_S: int = 5,
    min_A: int = 1,
    max_A: int = 3,
    min_K: int = 0,
    max_K: int = 2,
    min_gamma: float = 0.0,
    max_gamma: float = 0.95,
    sparse: bool | None = False,
    allow_zeros: bool = True,
) -> TabularCMDP:
    """A valid ``TabularCMDP`` with rewards and costs in [0, 1] (``r_bound = c_bound = 1``).

    ``sparse=None`` lets hypothesis choose dense or CSR ``P``. ``d0`` has full or partial
    support. Thresholds are ``+inf`` (set them with ``with_thresholds``).
    """
    S = draw(st.integers(min_S, max_S))
    A = draw(st.integers(min_A, max_A))
    K = draw(st.integers(min_K, max_K))
    # Discounts in (0, 0.01) only exercise float underflow of gamma^t: draw 0 or >= 0.01.
    low = max(min_gamma, 0.01)
    gamma_st = st.floats(low, max_gamma, allow_nan=False, width=64) if low <= max_gamma else None
    if min_gamma == 0.0 and gamma_st is not None:
        gamma_st = st.one_of(st.just(0.0), gamma_st)
    gamma = draw(gamma_st if gamma_st is not None else st.just(min_gamma))
    P = draw(stochastic_matrices(S * A, S, allow_zeros=allow_zeros))
    r = draw(hnp.arrays(np.float64, (S, A), elements=_unit))
    c = draw(hnp.arrays(np.float64, (K, S, A), elements=_unit))
    d0 = draw(stochastic_matrices(1, S, allow_zeros=allow_zeros))[0]
    use_sparse = draw(st.booleans()) if sparse is None else sparse
    P_arg = sp.csr_matrix(P) if use_sparse else P.reshape(S, A, S)
    return TabularCMDP(
        P=P_arg,
        r=r,
        c=c,
        gamma=gamma,
        d0=d0,
        r_bound=1.0,
        c_bound=1.0,
        info={"generator": "hypothesis.cmdps"},
    )


@st.composite
def cmdp_with_policy(draw, *, min_prob: float = 0.0, **cmdp_kwargs):
    """``(cmdp, pi)``: a CMDP from :func:`cmdps` and a policy for it."""
    m = draw(cmdps(**cmdp_kwargs))
    return m, draw(policies(m.S, m.A, min_prob=min_prob))


@st.composite
def cmdp_with_policies(draw, n: int = 2, *, min_prob: float = 0.0, **cmdp_kwargs):
    """``(cmdp, [pi_1, ..., pi_n])``: a CMDP and ``n`` policies for it."""
    m = draw(cmdps(**cmdp_kwargs))
    return m, [draw(policies(m.S, m.A, min_prob=min_prob)) for _ in range(n)]
