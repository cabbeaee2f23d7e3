"""Exact evaluation against independent computations."""

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import example, given

from lexi_tabular import (
    InvalidPolicyError,
    TabularCMDP,
    advantage,
    bellman_operator,
    bellman_optimality_operator,
    concentrability,
    evaluate,
    greedy_policy,
    occupancy,
    policy_iteration,
    policy_transition,
    reachable_states,
    value_iteration,
)
from lexi_tabular.generators import garnet
from lexi_tabular.strategies import cmdp_with_policies, cmdp_with_policy


def two_state():
    """Hand-computed example.

    State 0: action 0 stays (reward 1, cost 0); action 1 moves to 1 (reward 0, cost 1).
    State 1 is absorbing with reward 0.5 and cost 0.5 for both actions. gamma = 0.5.
    """
    P = np.zeros((2, 2, 2))
    P[0, 0, 0] = 1.0
    P[0, 1, 1] = 1.0
    P[1, :, 1] = 1.0
    r = np.array([[1.0, 0.0], [0.5, 0.5]])
    c = np.array([[[0.0, 1.0], [0.5, 0.5]]])
    return TabularCMDP(P=P, r=r, c=c, gamma=0.5, d0=np.array([1.0, 0.0]))


def test_hand_computed_two_state_example():
    m = two_state()
    # pi: in state 0 take action 0 with prob. 1/2.
    pi = np.array([[0.5, 0.5], [1.0, 0.0]])
    v = evaluate(m, pi)
    # V(1) = 0.5 / (1 - 0.5) = 1;  V(0) = 0.5*(1 + 0.5 V(0)) + 0.5*(0 + 0.5 V(1))
    #   => V(0) (1 - 0.25) = 0.5 + 0.25  => V(0) = 1.
    np.testing.assert_allclose(v.V_r, [1.0, 1.0], atol=1e-14)
    # Cost: Vc(1) = 1;  Vc(0) = 0.5*(0 + 0.5 Vc(0)) + 0.5*(1 + 0.5*1) => 0.75 Vc(0) = 0.75.
    np.testing.assert_allclose(v.V_c[0], [1.0, 1.0], atol=1e-14)
    np.testing.assert_allclose(v.Q_r, [[1.5, 0.5], [1.0, 1.0]], atol=1e-14)
    # Occupancy: d_s(0) = (1-g) / (1 - g/2) = 0.5/0.75 = 2/3;  d_s(1) = 1/3.
    np.testing.assert_allclose(v.state_occupancy, [2 / 3, 1 / 3], atol=1e-14)
    np.testing.assert_allclose(v.occupancy, [[1 / 3, 1 / 3], [1 / 3, 0.0]], atol=1e-14)
    assert v.J_r == pytest.approx(1.0, abs=1e-14)


@given(cmdp_with_policy(sparse=None, max_K=2))
def test_bellman_equation_holds(pair):
    m, pi = pair
    v = evaluate(m, pi)
    np.testing.assert_allclose(bellman_operator(m, v.Q_r, pi), v.Q_r, atol=1e-9, rtol=1e-9)
    for j in range(m.K):
        np.testing.assert_allclose(bellman_operator(m, v.Q_c[j], pi, j), v.Q_c[j], atol=1e-9)
    np.testing.assert_allclose((pi * v.Q_r).sum(1), v.V_r, atol=1e-9)


@given(cmdp_with_policy(sparse=None, max_K=2))
def test_returns_equal_occupancy_inner_products(pair):
    m, pi = pair
    v = evaluate(m, pi)
    assert v.occupancy.sum() == pytest.approx(1.0, abs=1e-9)
    assert v.J_r == pytest.approx(np.sum(v.occupancy * m.r) / (1 - m.gamma), abs=1e-8)
    assert v.J_r == pytest.approx(m.d0 @ v.V_r, abs=1e-12)
    for j in range(m.K):
        assert v.J_c[j] == pytest.approx(np.sum(v.occupancy * m.c[j]) / (1 - m.gamma), abs=1e-8)


@given(cmdp_with_policy(sparse=None))
def test_occupancy_satisfies_the_flow_constraints(pair):
    m, pi = pair
    d = occupancy(m, pi)
    P = m.P_dense()
    lhs = d.sum(1) - m.gamma * np.einsum("sa,sat->t", d, P)
    np.testing.assert_allclose(lhs, (1 - m.gamma) * m.d0, atol=1e-10)


@given(cmdp_with_policy(max_gamma=0.9, max_S=4))
def test_value_iteration_policy_iteration_and_linear_solve_agree(pair):
    m, _ = pair
    Q_vi, pi_vi = value_iteration(m, tol=1e-11)
    pi_pi, V_pi = policy_iteration(m)
    np.testing.assert_allclose(Q_vi.max(1), V_pi, atol=1e-8)
    # The linear solve of the greedy policy of VI gives the same optimal value.
    np.testing.assert_allclose(evaluate(m, pi_vi).V_r, V_pi, atol=1e-8)
    # Bellman optimality holds at Q*.
    np.testing.assert_allclose(bellman_optimality_operator(m, Q_vi), Q_vi, atol=1e-9)


def test_cost_minimisation_by_planning():
    m = two_state()
    pi, V = policy_iteration(m, 0, maximize=False)
    np.testing.assert_array_equal(pi[0], [1.0, 0.0])  # staying costs nothing
    assert V[0] == pytest.approx(0.0)
    Q, pig = value_iteration(m, 0, maximize=False)
    np.testing.assert_array_equal(pig[0], [1.0, 0.0])


def test_negative_control_wrong_discount_breaks_bellman_check():
    """The Bellman check can fail: values computed with a wrong gamma violate it."""
    m = garnet(6, 3, 3, K=1, gamma=0.9, rng=0)
    pi = np.full((6, 3), 1 / 3)
    wrong = evaluate(m.with_gamma(0.8), pi)
    resid = np.abs(bellman_operator(m, wrong.Q_r, pi) - wrong.Q_r).max()
    assert resid > 1e-3


def test_sparse_and_dense_agree_on_garnet():
    m = garnet(300, 4, 5, K=2, gamma=0.99, rng=1, sparse=False)
    ms = m.replace(P=sp.csr_matrix(m.P_flat))
    pi = np.random.default_rng(2).dirichlet(np.ones(4), size=300)
    a, b = evaluate(m, pi), evaluate(ms, pi)
    np.testing.assert_allclose(a.V_r, b.V_r, rtol=1e-9)
    np.testing.assert_allclose(a.V_c, b.V_c, rtol=1e-9)
    np.testing.assert_allclose(a.occupancy, b.occupancy, atol=1e-12)
    assert sp.issparse(policy_transition(ms, pi))


def test_sparse_solve_falls_back_on_slowly_mixing_chain():
    """A long deterministic corridor with gamma = 0.999: GMRES stalls, the LU fallback solves it."""
    S = 400
    P = sp.lil_matrix((S, S))
    for s in range(S):
        P[s, min(s + 1, S - 1)] = 1.0
    m = TabularCMDP(P=P.tocsr(), r=np.ones((S, 1)), c=None, gamma=0.999, d0=np.eye(S)[0])
    v = evaluate(m, np.ones((S, 1)))
    np.testing.assert_allclose(v.V_r, 1 / (1 - 0.999), rtol=1e-9)


def test_monte_carlo_agrees_with_exact_return():
    """Discounted returns of 4000 rollouts (horizon 200, gamma^200 < 1e-9) agree within 4 SE."""
    m = garnet(8, 3, 3, K=1, gamma=0.9, rng=3)
    rng = np.random.default_rng(4)
    pi = rng.dirichlet(np.ones(3), size=8)
    v = evaluate(m, pi)
    n, H = 4000, 200
    s = rng.choice(8, size=n, p=m.d0)
    G = np.zeros(n)
    Gc = np.zeros(n)
    P = m.P
    disc = 1.0
    for _ in range(H):
        a = (rng.random(n)[:, None] > np.cumsum(pi[s], axis=1)).sum(1)
        G += disc * m.r[s, a]
        Gc += disc * m.c[0, s, a]
        cum = np.cumsum(P[s, a], axis=1)
        s = (rng.random(n)[:, None] > cum).sum(1)
        s = np.minimum(s, 7)
        disc *= m.gamma
    for est, exact in ((G, v.J_r), (Gc, v.J_c[0])):
        se = est.std(ddof=1) / np.sqrt(n)
        assert abs(est.mean() - exact) < 4 * se


def test_advantage_and_greedy():
    Q = np.array([[1.0, 3.0], [2.0, 2.0]])
    pi = np.array([[0.5, 0.5], [1.0, 0.0]])
    np.testing.assert_allclose(advantage(Q, pi), [[-1.0, 1.0], [0.0, 0.0]])
    np.testing.assert_array_equal(greedy_policy(Q), [[0, 1], [1, 0]])
    np.testing.assert_array_equal(greedy_policy(Q, maximize=False), [[1, 0], [1, 0]])
    mask = np.array([[True, False], [True, True]])
    np.testing.assert_array_equal(greedy_policy(Q, mask=mask), [[1, 0], [1, 0]])
    with pytest.raises(ValueError, match="state 1 allows no action"):
        greedy_policy(Q, mask=np.array([[True, True], [False, False]]))


BAD_POLICIES = [
    (np.ones((2, 3)) / 3, "shape"),
    (np.array([[1.5, -0.5], [1.0, 0.0]]), ">= 0"),
    (np.array([[0.5, 0.4], [1.0, 0.0]]), "sums to"),
    (np.array([[np.nan, 1.0], [1.0, 0.0]]), "not finite"),
]


@pytest.mark.parametrize("pi,words", BAD_POLICIES)
def test_invalid_policies_raise_value_error(pi, words):
    with pytest.raises(InvalidPolicyError, match=words):
        evaluate(two_state(), pi)
    assert issubclass(InvalidPolicyError, ValueError)


def test_concentrability_hand_example():
    m = two_state()
    stay = np.array([[1.0, 0.0], [1.0, 0.0]])
    half = np.array([[0.5, 0.5], [1.0, 0.0]])
    # d^stay = [[1, 0], [0, 0]];  d^half = [[1/3, 1/3], [1/3, 0]].
    assert concentrability(m, stay, half) == pytest.approx(3.0)
    assert concentrability(m, stay, half, kind="chi2") == pytest.approx(3.0)
    assert concentrability(m, half, stay) == float("inf")
    assert concentrability(m, [stay, half], half) == pytest.approx(3.0)
    assert concentrability(m, half, half) == pytest.approx(1.0)
    np.testing.assert_array_equal(reachable_states(m, stay), [True, False])


@given(cmdp_with_policies(n=2, min_prob=0.05))
@example(
    pair=(two_state(), [np.array([[1.0, 0.0], [1.0, 0.0]]), np.array([[0.5, 0.5], [0.5, 0.5]])])
)
def test_concentrability_is_the_least_constant_of_assumption_1(pair):
    """C is the least constant with d^pi <= C d^{pi_b} (assumption_1), and C >= 1."""
    m, (pi, pi_b) = pair
    C = concentrability(m, pi, pi_b)
    d, d_b = occupancy(m, pi), occupancy(m, pi_b)
    if np.isfinite(C):
        assert C >= 1 - 1e-9
        assert (d <= C * d_b + 1e-12).all()
        assert not (d <= 0.999 * C * d_b + 1e-15).all() or C == 0
        chi2 = concentrability(m, pi, pi_b, kind="chi2")
        assert 1 - 1e-9 <= chi2 <= C + 1e-9


@pytest.mark.parametrize("S", [2000])
def test_large_sparse_model_evaluates(S):
    m = garnet(S, 10, 5, K=3, gamma=0.99, rng=5, sparse=True)
    pi = np.full((S, 10), 0.1)
    v = evaluate(m, pi)
    assert v.J_r == pytest.approx(np.sum(v.occupancy * m.r) / (1 - m.gamma), rel=1e-9)
