"""The shared hypothesis strategies produce valid objects by construction, and the variety
(zeros, sparse supports) they promise."""

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import find, given, settings
from hypothesis import strategies as st
from hypothesis.errors import NoSuchExample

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


def _uniform_model(S: int, A: int) -> TabularCMDP:
    return TabularCMDP(
        P=np.full((S, A, S), 1 / S), r=np.zeros((S, A)), c=None, gamma=0.5, d0=np.full(S, 1 / S)
    )


def zero_mass_example(strategy: st.SearchStrategy[np.ndarray]) -> np.ndarray | None:
    """A policy from ``strategy`` with an exact zero entry, found by a derandomized search
    of 200 examples, or ``None`` if the search finds none."""
    try:
        return find(
            strategy,
            lambda pi: bool((pi == 0.0).any()),
            settings=settings(derandomize=True, database=None, max_examples=200),
        )
    except NoSuchExample:
        return None


@given(st.integers(1, 4), st.integers(2, 4), st.data())
def test_policies_are_valid(S, A, data):
    pi = data.draw(policies(S, A))
    check_policy(_uniform_model(S, A), pi)


@pytest.mark.parametrize("S, A", [(1, 2), (3, 2), (4, 4)])
def test_policies_can_put_zero_mass(S, A):
    pi = zero_mass_example(policies(S, A))
    assert pi is not None, f"policies({S}, {A}) never put zero mass on an action"
    check_policy(_uniform_model(S, A), pi)
    assert (pi == 0.0).any()


@pytest.mark.parametrize(
    "strategy",
    [
        policies(3, 2, allow_zeros=False),
        policies(3, 2, min_prob=0.01),
        policies(3, 2).map(lambda pi: 0.5 * pi + 0.25),  # mixed with uniform: never zero
    ],
    ids=["allow_zeros=False", "min_prob", "mixed_with_uniform"],
)
def test_control_zero_mass_search_fails_on_a_strategy_without_zeros(strategy):
    assert zero_mass_example(strategy) is None
