"""``compare_to_optimum``: a policy's exact returns, violations and gaps to the exact
lexicographic optimum, on a one-state model whose every number is checked by hand."""

import numpy as np
import pytest

from lexi_tabular import TabularCMDP, compare_to_optimum, garnet, uniform_policy


def one_state(kappa: float) -> TabularCMDP:
    """One state, two actions: action 0 pays reward 1 and cost 1, action 1 nothing;
    gamma = 1/2, so J = 2 * (probability of action 0)."""
    return TabularCMDP(
        P=np.ones((1, 2, 1)),
        r=np.array([[1.0, 0.0]]),
        c=np.array([[[1.0, 0.0]]]),
        gamma=0.5,
        d0=np.ones(1),
        kappa=np.array([kappa]),
    )


def test_hand_checked_violation_and_gaps():
    m = one_state(0.5)
    out = compare_to_optimum(np.array([[0.5, 0.5]]), m, pi_b=np.array([[0.0, 1.0]]))
    assert out.J_r == pytest.approx(1.0) and out.J_c == pytest.approx([1.0])
    assert out.violation == pytest.approx([0.5]) and not out.safe
    free, support = out.references
    assert free.name == "unrestricted" and support.name == "Support(pi_b)"
    # unrestricted optimum: P(action 0) = 1/4, J_r* = J_c* = 1/2
    assert free.J_r == pytest.approx(0.5) and free.J_c == pytest.approx([0.5])
    assert free.reward_gap == pytest.approx(-0.5)  # the unsafe policy earns more
    assert free.cost_excess == pytest.approx([0.5])
    # only action 1 in the data: J_r* = J_c* = 0
    assert support.J_r == pytest.approx(0.0, abs=1e-9)
    assert support.reward_gap == pytest.approx(-1.0)
    assert not free.relaxed[0] and "VIOLATED by 0.5" in out.summary()


def test_safe_policy_and_unreachable_threshold():
    safe = compare_to_optimum(np.array([[0.25, 0.75]]), one_state(0.5))
    assert safe.safe and safe.violation == pytest.approx([0.0])
    assert safe.references[0].reward_gap == pytest.approx(0.0, abs=1e-9)
    # kappa below the least achievable cost 0: the stage is relaxed, J_c* = 0
    out = compare_to_optimum(np.array([[0.0, 1.0]]), one_state(-1.0))
    ref = out.references[0]
    assert ref.relaxed[0] and ref.J_c == pytest.approx([0.0], abs=1e-9)
    assert out.violation == pytest.approx([1.0]) and "unreachable" in out.summary()


def test_accepts_results_with_a_policy_and_checks_inputs():
    m = garnet(S=6, A=3, branching=2, K=2, gamma=0.8, rng=0).with_thresholds([2.0, 2.0])
    sol = compare_to_optimum(uniform_policy(m), m).references[0].result.solution
    again = compare_to_optimum(sol, m)  # a Solution carries .policy
    assert again.references[0].reward_gap == pytest.approx(0.0, abs=1e-7)
    with pytest.raises(ValueError, match="kappa"):
        compare_to_optimum(uniform_policy(m), m, kappa=[1.0])
    with pytest.raises(ValueError):
        compare_to_optimum(np.ones((6, 2)), m)
