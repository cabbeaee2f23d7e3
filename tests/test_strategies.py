"""The shared hypothesis strategies produce valid objects by construction (STYLE.md item 8)."""

import numpy as np
import scipy.sparse as sp
from hypothesis import given
from hypothesis import strategies as st

from lexi_tabular import TabularCMDP, check_policy
from lexi_tabular.strategies import (
    cmdp_with_policies,
    cmdp_with_policy,
    cmdps,
    deterministic_policies,
    policies,
    q_functions,
    stochastic_matrices,
)


@given(st.integers(1, 6), st.integers(1, 6), st.data())
def test_stochastic_matrices_are_row_stochastic(rows, cols, data):
    M = data.draw(stochastic_matrices(rows, cols))
    assert M.shape == (rows, cols)
    assert (M >= 0).all()
    np.testing.assert_allclose(M.sum(axis=1), 1.0, atol=1e-12)


@given(cmdps(sparse=None, max_K=3))
def test_cmdps_are_valid_and_within_bounds(m):
    assert isinstance(m, TabularCMDP)
    assert 1 <= m.S <= 5 and 1 <= m.A <= 3 and 0 <= m.K <= 3
    assert 0 <= m.gamma <= 0.95
    assert m.r.min(initial=0) >= 0 and m.r.max(initial=0) <= 1
    if m.is_sparse:
        assert sp.issparse(m.P)


@given(cmdps(min_S=3, max_S=3, min_A=2, max_A=2, min_K=1, max_K=1))
def test_cmdps_respect_exact_sizes(m):
    assert (m.S, m.A, m.K) == (3, 2, 1)


@given(cmdp_with_policy(min_prob=0.05))
def test_policies_with_floor_have_full_support(pair):
    m, pi = pair
    check_policy(m, pi)
    assert (pi >= 0.05 - 1e-12).all()


@given(cmdp_with_policies(n=3))
def test_cmdp_with_policies_gives_n_valid_policies(pair):
    m, pis = pair
    assert len(pis) == 3
    for pi in pis:
        check_policy(m, pi)


@given(st.integers(1, 5), st.integers(1, 4), st.data())
def test_deterministic_policies_are_one_hot(S, A, data):
    pi = data.draw(deterministic_policies(S, A))
    assert set(np.unique(pi)) <= {0.0, 1.0}
    np.testing.assert_array_equal(pi.sum(axis=1), 1.0)


@given(st.data())
def test_q_functions_bounded(data):
    Q = data.draw(q_functions(3, 2, bound=2.0))
    assert Q.shape == (3, 2) and np.abs(Q).max() <= 2.0


@given(st.integers(1, 4), st.integers(2, 4), st.data())
def test_policies_can_put_zero_mass(S, A, data):
    pi = data.draw(policies(S, A))
    check_policy(
        TabularCMDP(
            P=np.full((S, A, S), 1 / S), r=np.zeros((S, A)), c=None, gamma=0.5, d0=np.full(S, 1 / S)
        ),
        pi,
    )
