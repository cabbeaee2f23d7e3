"""Cross-checks of the exact solvers (issue 3) against independent methods.

Every returned policy is re-evaluated exactly (``evaluation.evaluate``) and must reproduce
the program's objective and constraint values to 1e-7 relative (``assert_exact``).
"""

from __future__ import annotations

import itertools
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

from lexi_tabular.cmdp import TabularCMDP
from lexi_tabular.errors import InfeasibleError, InvalidPolicyError
from lexi_tabular.evaluation import (
    evaluate,
    evaluate_nu,
    policy_iteration,
    uniform_policy,
    value_iteration,
)
from lexi_tabular.generators import garnet
from lexi_tabular.solvers import (
    KLBall,
    SolverInaccurateWarning,
    Support,
    occupancy_kl,
    policy_from_occupancy,
    solve_cmdp,
    solve_kl_dataset_weighted,
    solve_lexicographic,
)
from lexi_tabular.strategies import cmdps

RTOL = 1e-7


def close(a, b, scale: float, rtol: float = RTOL) -> bool:
    """``|a - b| <= rtol * max(|a|, |b|, scale)`` elementwise."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    return bool(np.all(np.abs(a - b) <= rtol * np.maximum(np.maximum(abs(a), abs(b)), scale)))


def assert_exact(cmdp: TabularCMDP, sol, *, kappa=None, objective: str = "J_r"):
    """The policy, evaluated exactly, reproduces the solution's values (1e-7 relative)."""
    ev = evaluate(cmdp, sol.policy)
    scale = 1.0 / (1.0 - cmdp.gamma) * 1e-3
    assert close(ev.J_r, sol.J_r, scale)
    assert close(ev.J_c, sol.J_c, scale)
    obj = ev.J_r if objective == "J_r" else ev.J_c[int(objective)]
    assert close(obj, sol.objective, scale), (obj, sol.objective)
    if kappa is not None:
        kappa = np.asarray(kappa, float)
        fin = np.isfinite(kappa)
        assert np.all(ev.J_c[fin] <= kappa[fin] + RTOL * np.maximum(abs(kappa[fin]), scale))
    return ev


def model(S=12, A=3, K=1, gamma=0.9, seed=0, **kw) -> TabularCMDP:
    return garnet(S, A, min(3, S), K=K, gamma=gamma, rng=seed, **kw)


def binding_kappa(m: TabularCMDP, frac: float = 0.5) -> np.ndarray:
    """Thresholds between each cost's least value and the reward-greedy policy's cost."""
    kap = []
    greedy = solve_cmdp(m, constraints=np.full(m.K, np.inf))
    for j in range(m.K):
        lo = solve_cmdp(m, maximize=j, constraints=np.full(m.K, np.inf)).objective
        kap.append(lo + frac * (greedy.J_c[j] - lo))
    return np.array(kap)


# ---------------------------------------------------------------------- unconstrained
@pytest.mark.parametrize("sparse", [False, True])
@pytest.mark.parametrize("seed", [0, 1])
def test_unconstrained_lp_equals_value_and_policy_iteration(seed, sparse):
    m = model(S=15, A=4, K=1, gamma=0.92, seed=seed, sparse=sparse)
    sol = solve_cmdp(m, constraints=[np.inf])
    assert_exact(m, sol)
    Q, _ = value_iteration(m, tol=1e-11)
    pi_pi, V_pi = policy_iteration(m)
    assert close(sol.J_r, m.d0 @ Q.max(axis=1), 1.0, 1e-9)
    assert close(sol.J_r, m.d0 @ V_pi, 1.0, 1e-10)
    # The flow duals are the optimal value function (no constraint: lambda = 0).
    assert close(sol.duals.value, V_pi, 1.0, 1e-8)
    assert np.all(sol.duals.cost == 0)


def test_cost_minimisation_equals_value_iteration_min():
    m = model(S=10, A=3, K=2, seed=3)
    sol = solve_cmdp(m, maximize=1, constraints=[np.inf, np.inf])
    assert_exact(m, sol, objective="1")
    Q, _ = value_iteration(m, 1, maximize=False, tol=1e-11)
    assert close(sol.objective, m.d0 @ Q.min(axis=1), 1.0, 1e-9)


# ---------------------------------------------------------------------- one constraint
def lagrangian_dual(m: TabularCMDP, kappa: float, iters: int = 200):
    """``min_{lam >= 0} max_pi J_{r - lam c}(pi) + lam kappa`` by bisection on the
    subgradient ``kappa - J_c(pi_lam)``, with exact policy iteration; the LP optimum
    mixes the two deterministic policies on either side of the switching ``lam``."""

    def best(lam):
        pi, _ = policy_iteration(m, m.r - lam * m.c[0])
        ev = evaluate(m, pi)
        return ev

    lo, hi = 0.0, 1.0
    if best(0.0).J_c[0] <= kappa:
        return 0.0, best(0.0).J_r
    while best(hi).J_c[0] > kappa:
        hi *= 2
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        if best(mid).J_c[0] > kappa:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-13:
            break
    e_lo, e_hi = best(lo), best(hi)  # infeasible side, feasible side
    alpha = (kappa - e_hi.J_c[0]) / (e_lo.J_c[0] - e_hi.J_c[0])
    return 0.5 * (lo + hi), alpha * e_lo.J_r + (1 - alpha) * e_hi.J_r


@pytest.mark.parametrize("seed", [0, 5, 7])
def test_one_constraint_matches_lagrangian_dual(seed):
    m = model(S=10, A=3, K=1, gamma=0.9, seed=seed)
    kap = binding_kappa(m, 0.4)
    sol = solve_cmdp(m, constraints=kap)
    assert_exact(m, sol, kappa=kap)
    lam, value = lagrangian_dual(m, float(kap[0]))
    assert close(sol.objective, value, 1.0, 1e-8)
    assert close(sol.duals.cost[0], lam, 1e-3, 1e-6)
    # The constraint binds, and the flow duals are the Lagrangian value function.
    assert close(sol.J_c[0], kap[0], 1.0)
    V_lag, _ = evaluate_nu(m, sol.policy, m.r - sol.duals.cost[0] * m.c[0])
    visited = sol.occupancy.sum(axis=1) > 1e-12
    assert close(sol.duals.value[visited], V_lag[visited], 1.0, 1e-7)
    assert close(m.d0 @ sol.duals.value + sol.duals.cost @ kap, sol.objective, 1.0, 1e-8)


def test_highs_and_clarabel_agree_on_values_and_duals():
    m = model(S=12, A=3, K=2, seed=11)
    kap = binding_kappa(m, 0.5)
    a = solve_cmdp(m, constraints=kap, solver="HIGHS")
    b = solve_cmdp(m, constraints=kap, solver="CLARABEL")
    assert a.solver == "HIGHS" and b.solver == "CLARABEL"
    assert close(a.objective, b.objective, 1.0, 1e-8)
    assert close(a.duals.cost, b.duals.cost, 1e-2, 1e-6)
    assert_exact(m, a, kappa=kap)
    assert_exact(m, b, kappa=kap)


# ---------------------------------------------------------------------- brute force
def deterministic_values(m: TabularCMDP):
    rows = []
    for acts in itertools.product(range(m.A), repeat=m.S):
        pi = np.zeros((m.S, m.A))
        pi[np.arange(m.S), acts] = 1.0
        ev = evaluate(m, pi)
        rows.append(np.concatenate([[ev.J_r], ev.J_c]))
    return np.array(rows)


@settings(max_examples=12)
@given(
    m=cmdps(min_S=1, max_S=4, max_A=3, min_K=1, max_K=2, max_gamma=0.9), frac=st.floats(0.05, 1.5)
)
def test_brute_force_over_deterministic_mixtures(m, frac):
    vals = deterministic_values(m)
    lo, hi = vals[:, 1:].min(axis=0), vals[:, 1:].max(axis=0)
    kap = lo + frac * (hi - lo) + 1e-6
    # max_w sum w J_r s.t. sum w J_c <= kappa, w in the simplex (no flow constraints).
    res = linprog(
        -vals[:, 0],
        A_ub=vals[:, 1:].T,
        b_ub=kap,
        A_eq=np.ones((1, len(vals))),
        b_eq=[1.0],
        bounds=(0, None),
        method="highs",
    )
    try:
        sol = solve_cmdp(m, constraints=kap)
    except InfeasibleError:
        assert res.status == 2
        return
    assert res.status == 0
    assert close(sol.objective, -res.fun, 1.0, 1e-7)
    assert_exact(m, sol, kappa=kap)


# ---------------------------------------------------------------------- lexicographic
def hand_example():
    """One state, gamma = 1/2 (so J = 2 * E_pi[nu]); actions (r, c0, c1):
    a0 = (1, 0, 1), a1 = (1/2, 1, 0), a2 = (0, 1/2, 1/2); kappa = (1/2, 1/2).

    Order (0, 1): stage 1 min J_c0 = 0 <= 1/2, feasible set p1 + p2/2 <= 1/4; stage 2
    min J_c1 = 2 min (p0 + p2/2) = 3/2 > 1/2 (relaxed: held on p1 + p2/2 = 1/4); final
    max J_r = 2 (p0 + p1/2) on that face: p = (3/4, 1/4, 0), J_r = 7/4.
    Order (1, 0), by the symmetry a0 <-> a1, c0 <-> c1: p = (1/4, 3/4, 0), J_r = 5/4.
    """
    P = np.ones((1, 3, 1))
    r = np.array([[1.0, 0.5, 0.0]])
    c = np.array([[[0.0, 1.0, 0.5]], [[1.0, 0.0, 0.5]]])
    return TabularCMDP(P=P, r=r, c=c, gamma=0.5, d0=[1.0], kappa=[0.5, 0.5])


def test_hand_two_cost_example_order_changes_the_answer():
    m = hand_example()
    a = solve_lexicographic(m, order=[0, 1], on_infeasible="relax")
    b = solve_lexicographic(m, order=[1, 0], on_infeasible="relax")
    assert close(a.solution.J_r, 7 / 4, 1.0, 1e-9)
    assert close(b.solution.J_r, 5 / 4, 1.0, 1e-9)
    assert close(a.policy, [[0.75, 0.25, 0.0]], 1.0, 1e-8)
    assert close(b.policy, [[0.25, 0.75, 0.0]], 1.0, 1e-8)
    sa = a.stages
    assert [s.cost for s in sa] == [0, 1]
    assert close([sa[0].optimum, sa[1].optimum], [0.0, 1.5], 1.0, 1e-9)
    assert not sa[0].relaxed and sa[1].relaxed and sa[1].held_on_face
    assert sa[0].binding and sa[1].binding
    assert close(a.solution.J_c, [0.5, 1.5], 1.0, 1e-9)
    assert_exact(m, a.solution)
    with pytest.raises(InfeasibleError) as err:
        solve_lexicographic(m, order=[0, 1])
    assert "stage 2" in str(err.value) and close(err.value.least_value, 1.5, 1.0, 1e-9)


def test_lexicographic_stages_hold_and_beat_sampled_policies():
    m = model(S=8, A=3, K=2, gamma=0.85, seed=2)
    kap = binding_kappa(m, 0.6)
    res = solve_lexicographic(m, kappa=kap)
    final = assert_exact(m, res.solution)
    for stage in res.stages:
        assert not stage.relaxed
        assert final.J_c[stage.cost] <= stage.threshold + 1e-8
        # Each stage's optimum is the least value over the earlier stages' set.
        earlier = {s.cost: s.threshold for s in res.stages[: res.stages.index(stage)]}
        lo = solve_cmdp(m, maximize=stage.cost, constraints=earlier or {0: np.inf})
        assert close(stage.optimum, lo.objective, 1.0, 1e-8)
        assert_exact(m, stage.solution, objective=str(stage.cost))
    # With every stage feasible, Definition 3 is the CMDP with both constraints.
    direct = solve_cmdp(m, constraints=kap)
    assert close(res.solution.J_r, direct.J_r, 1.0, 1e-8)
    # Sampled policies that meet every stage constraint earn no more reward.
    rng = np.random.default_rng(0)
    n_feasible = 0
    for _ in range(300):
        pi = rng.dirichlet(np.full(m.A, 0.3), size=m.S)
        ev = evaluate(m, pi)
        if np.all(ev.J_c <= kap):
            n_feasible += 1
            assert ev.J_r <= res.solution.J_r + 1e-9
    assert n_feasible > 0


def test_lexicographic_relaxed_face_is_exact_and_slack_is_an_option():
    m = model(S=10, A=3, K=2, gamma=0.9, seed=4)
    lo = [solve_cmdp(m, maximize=j, constraints=[np.inf, np.inf]).objective for j in range(2)]
    kap = np.array([lo[0] - 0.1, lo[1] - 0.1])  # both stages infeasible: both relaxed
    res = solve_lexicographic(m, kappa=kap, on_infeasible="relax")
    assert all(s.relaxed and s.held_on_face for s in res.stages)
    ev = assert_exact(m, res.solution)
    # Held at the optima: the final policy attains each stage's optimum.
    assert close(ev.J_c[0], res.stages[0].optimum, 1.0, 1e-7)
    assert close(ev.J_c[1], res.stages[1].optimum, 1.0, 1e-7)
    assert close(res.stages[0].optimum, lo[0], 1.0, 1e-8)
    # Independent check of stage 2 on the face: min J_c1 s.t. J_c0 <= optimum_0 (+1e-9).
    s2 = solve_cmdp(m, maximize=1, constraints={0: res.stages[0].optimum + 1e-9})
    assert close(res.stages[1].optimum, s2.objective, 1.0, 1e-6)
    # The thresholded relaxation with a slack: thresholds optimum + slack, reward no lower.
    slack = solve_lexicographic(m, kappa=kap, on_infeasible="relax", slack=0.05)
    assert close(slack.stages[0].threshold, res.stages[0].optimum + 0.05, 1.0, 1e-9)
    assert slack.solution.J_r >= res.solution.J_r - 1e-9
    assert_exact(m, slack.solution)


# ---------------------------------------------------------------------- support / KL
def test_support_restriction_equals_masked_value_iteration():
    m = model(S=12, A=4, K=1, seed=6)
    rng = np.random.default_rng(1)
    mask = rng.random((m.S, m.A)) < 0.5
    mask[np.arange(m.S), rng.integers(0, m.A, m.S)] = True
    sol = solve_cmdp(m, constraints=[np.inf], restrict=Support(mask=mask))
    assert_exact(m, sol)
    assert np.all(sol.policy[~mask] == 0)
    Q, _ = value_iteration(m, mask=mask, tol=1e-11)
    assert close(sol.J_r, m.d0 @ np.where(mask, Q, -np.inf).max(axis=1), 1.0, 1e-9)
    # counts and pi_b give the same restriction.
    counts = np.where(mask, rng.integers(1, 5, mask.shape), 0)
    pi_b = counts / counts.sum(axis=1, keepdims=True)
    for restr in (Support(counts=counts), Support(pi_b=pi_b)):
        assert close(solve_cmdp(m, constraints=[np.inf], restrict=restr).J_r, sol.J_r, 1.0, 1e-9)


def test_unvisited_states_follow_the_behaviour_policy():
    # State 2 is unreachable from d0 = state 0 (states 0, 1 only lead to 0, 1).
    P = np.zeros((3, 2, 3))
    P[0, :, 1] = 1.0
    P[1, :, 0] = 1.0
    P[2, :, 2] = 1.0
    r = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0]])
    m = TabularCMDP(P=P, r=r, c=np.zeros((0, 3, 2)), gamma=0.9, d0=[1.0, 0.0, 0.0])
    pi_b = np.array([[0.5, 0.5], [0.5, 0.5], [0.2, 0.8]])
    sol = solve_cmdp(m, restrict=Support(pi_b=pi_b))
    assert close(sol.policy[2], pi_b[2], 1.0, 0)
    assert close(solve_cmdp(m).policy[2], [0.5, 0.5], 1.0, 0)
    # An empty support at an unreachable state is allowed.
    mask = np.array([[True, True], [True, True], [False, False]])
    assert close(solve_cmdp(m, restrict=Support(mask=mask)).J_r, 10.0, 1.0, 1e-9)
    assert close(policy_from_occupancy(np.zeros((3, 2)), mask), np.full((3, 2), 0.5), 1.0, 0)


def kl_model():
    m = model(S=10, A=3, K=1, seed=8)
    pi_b = np.random.default_rng(3).dirichlet(np.ones(m.A), size=m.S)
    return m, pi_b


def test_kl_ball_limits_monotone_and_binding():
    m, pi_b = kl_model()
    ev_b = evaluate(m, pi_b)
    free = solve_cmdp(m, constraints=[np.inf])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SolverInaccurateWarning)
        tiny = solve_cmdp(m, constraints=[np.inf], restrict=KLBall(pi_b, 1e-9))
    # eps -> 0: pi_b's values (Pinsker: |J - J_b| <= r_max / (1-g) * sqrt(2 eps)).
    assert abs(tiny.J_r - ev_b.J_r) <= 10 * np.sqrt(2e-9) * 1.5
    assert close(tiny.policy, pi_b, 1.0, 1e-3)
    big = solve_cmdp(m, constraints=[np.inf], restrict=KLBall(pi_b, 50.0))
    assert close(big.J_r, free.J_r, 1.0, 1e-7)
    assert_exact(m, big)
    values = []
    for eps in (0.01, 0.05, 0.2, 1.0):
        sol = solve_cmdp(m, constraints=[np.inf], restrict=KLBall(pi_b, eps))
        assert_exact(m, sol)
        values.append(sol.J_r)
        kl = occupancy_kl(sol.occupancy, pi_b)
        assert kl <= eps * (1 + 1e-6)
        assert sol.duals.kl > 0  # binding below the unrestricted optimum's KL
        assert abs(kl - eps) <= 1e-6 * max(eps, 1)
    assert np.all(np.diff(values) > 0)
    assert values[-1] <= free.J_r + 1e-9 and values[0] >= ev_b.J_r - 1e-9
    # The KL multiplier is d J / d eps: compare with a finite difference.
    h = 1e-4
    up = solve_cmdp(m, constraints=[np.inf], restrict=KLBall(pi_b, 0.2 + h)).J_r
    dn = solve_cmdp(m, constraints=[np.inf], restrict=KLBall(pi_b, 0.2 - h)).J_r
    mid = solve_cmdp(m, constraints=[np.inf], restrict=KLBall(pi_b, 0.2))
    assert close(mid.duals.kl, (up - dn) / (2 * h), 1.0, 1e-3)


def test_kl_ball_with_a_cost_constraint_and_lexicographic():
    m, pi_b = kl_model()
    ev_b = evaluate(m, pi_b)
    kap = np.array([0.97 * ev_b.J_c[0]])
    sol = solve_cmdp(m, constraints=kap, restrict=KLBall(pi_b, 0.1))
    assert_exact(m, sol, kappa=kap)
    res = solve_lexicographic(m, kappa=kap, restrict=KLBall(pi_b, 0.1))
    assert close(res.solution.J_r, sol.J_r, 1.0, 1e-6)
    with pytest.raises(InfeasibleError) as err:
        solve_cmdp(m, constraints=[0.5 * ev_b.J_c[0]], restrict=KLBall(pi_b, 1e-3))
    assert err.value.least_value > 0.5 * ev_b.J_c[0]


def test_dataset_weighted_kl_local_solution_is_feasible_and_improves_on_pi_b():
    m, pi_b = kl_model()
    sol = solve_kl_dataset_weighted(m, pi_b, 0.1, starts=2)
    assert sol.status == "local_optimum" and "local" in sol.solver
    w = evaluate(m, pi_b).state_occupancy
    kl = np.sum(w[:, None] * sol.policy * np.log(np.clip(sol.policy, 1e-300, None) / pi_b))
    assert kl <= 0.1 + 1e-6
    assert sol.J_r > evaluate(m, pi_b).J_r
    assert_exact(m, sol)


# ---------------------------------------------------------------------- the exact check
def test_exact_check_rejects_a_broken_policy():
    """Negative control: the re-evaluation check catches a perturbed policy."""
    m = model(S=10, A=3, K=1, seed=9)
    sol = solve_cmdp(m, constraints=binding_kappa(m))
    bad = np.roll(sol.policy, 1, axis=1)
    broken = type(sol)(**{**sol.__dict__, "policy": bad})
    with pytest.raises(AssertionError):
        assert_exact(m, broken)


# ---------------------------------------------------------------------- bad input
def test_infeasible_threshold_names_the_constraint_and_least_value():
    m = model(S=8, A=3, K=2, seed=10)
    lo0 = solve_cmdp(m, maximize=0, constraints=[np.inf, np.inf]).objective
    with pytest.raises(InfeasibleError) as err:
        solve_cmdp(m, constraints=[lo0 - 0.1, np.inf])
    assert err.value.constraint == "J_c[0]"
    assert close(err.value.least_value, lo0, 1.0, 1e-8)
    # Cost 1 feasible alone but not jointly with cost 0 held at its minimum.
    lo1 = solve_cmdp(m, maximize=1, constraints={0: lo0 + 1e-9}).objective
    lo1_free = solve_cmdp(m, maximize=1, constraints=[np.inf, np.inf]).objective
    if lo1 > lo1_free + 1e-6:
        kap1 = 0.5 * (lo1 + lo1_free)
        with pytest.raises(InfeasibleError) as err:
            solve_cmdp(m, constraints=[lo0 + 1e-9, kap1])
        assert err.value.constraint == "J_c[1]"
    # Lexicographic: a stage that cannot be met raises, naming the stage.
    with pytest.raises(InfeasibleError) as err:
        solve_lexicographic(m, kappa=[lo0 - 0.1, np.inf])
    assert "stage 1" in str(err.value) and close(err.value.least_value, lo0, 1.0, 1e-8)


def test_bad_input_errors():
    m = model(S=6, A=3, K=2, seed=12)
    with pytest.raises(ValueError, match="does not exist"):
        solve_lexicographic(m, order=[0, 2])
    with pytest.raises(ValueError, match="twice"):
        solve_lexicographic(m, order=[1, 1])
    with pytest.raises(ValueError, match="eps_kl"):
        KLBall(uniform_policy(m), -0.1)
    with pytest.raises(ValueError, match="on_infeasible"):
        solve_lexicographic(m, on_infeasible="ignore")
    with pytest.raises(ValueError, match="out of range"):
        solve_cmdp(m, maximize=5)
    with pytest.raises(ValueError, match="exactly one"):
        Support()
    with pytest.raises(InvalidPolicyError):
        KLBall(np.ones((m.S, m.A)), 0.1).allowed(m)
    with pytest.raises(ValueError, match="solver"):
        solve_cmdp(m, solver="GUROBI")
    # A support that excludes every action of a reachable state.
    mask = np.ones((m.S, m.A), dtype=bool)
    mask[0] = False  # d0 is uniform: state 0 is reachable
    with pytest.raises(InfeasibleError, match="state 0"):
        solve_cmdp(m, restrict=Support(mask=mask))


# ---------------------------------------------------------------------- decomposition
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_decomposition_backend_agrees_with_the_lp(seed):
    m = model(S=30, A=4, K=2, gamma=0.9, seed=seed, sparse=seed == 2)
    kap = binding_kappa(m, 0.4)
    a = solve_cmdp(m, constraints=kap)
    b = solve_cmdp(m, constraints=kap, backend="decomposition")
    assert b.solver == "column generation"
    assert close(a.objective, b.objective, 1.0, 1e-9)
    assert close(a.duals.cost, b.duals.cost, 1e-3, 1e-6)
    assert close(a.duals.value, b.duals.value, 1.0, 1e-7)
    assert_exact(m, b, kappa=kap)
    c = solve_cmdp(m, maximize=1, constraints={0: kap[0]}, backend="decomposition")
    assert close(
        c.objective, solve_cmdp(m, maximize=1, constraints={0: kap[0]}).objective, 1.0, 1e-9
    )


def test_decomposition_support_and_infeasible():
    m = model(S=20, A=3, K=1, seed=3)
    rng = np.random.default_rng(2)
    mask = rng.random((m.S, m.A)) < 0.6
    mask[np.arange(m.S), rng.integers(0, m.A, m.S)] = True
    kap = binding_kappa(m, 0.5)
    a = solve_cmdp(m, constraints=kap, restrict=Support(mask=mask))
    b = solve_cmdp(m, constraints=kap, restrict=Support(mask=mask), backend="decomposition")
    assert close(a.objective, b.objective, 1.0, 1e-9)
    assert np.all(b.policy[~mask] == 0)
    lo = solve_cmdp(m, maximize=0, constraints=[np.inf]).objective
    with pytest.raises(InfeasibleError) as err:
        solve_cmdp(m, constraints=[lo - 0.1], backend="decomposition")
    assert close(err.value.least_value, lo, 1.0, 1e-8)
    with pytest.raises(ValueError, match="Support"):
        solve_cmdp(m, restrict=KLBall(uniform_policy(m), 0.1), backend="decomposition")


# ---------------------------------------------------------------------- decomposition: K = 3
def lex_cases(m: TabularCMDP):
    """Thresholds: every stage feasible; the later stages relaxed; every stage relaxed."""
    inf = np.full(m.K, np.inf)
    lo = np.array([solve_cmdp(m, maximize=j, constraints=inf).objective for j in range(m.K)])
    greedy = solve_cmdp(m, constraints=inf).J_c
    return {
        "feasible": lo + 0.5 * (greedy - lo),
        "tight": lo + 0.05 * (greedy - lo),
        "relaxed": lo - 0.1,
    }


@pytest.mark.parametrize(
    "seed, case, sparse",
    [(0, "feasible", False), (0, "tight", False), (0, "relaxed", False), (3, "tight", True)],
)
def test_lexicographic_decomposition_agrees_with_the_lp(seed, case, sparse):
    m = garnet(25, 4, 3, K=3, gamma=0.9, rng=seed, sparse=sparse)
    kap = lex_cases(m)[case]
    a = solve_lexicographic(m, kappa=kap, on_infeasible="relax")
    b = solve_lexicographic(m, kappa=kap, on_infeasible="relax", backend="decomposition")
    assert b.solution.solver == "column generation"
    if case == "relaxed":
        assert all(s.relaxed and s.held_on_face for s in b.stages)
    assert [s.relaxed for s in a.stages] == [s.relaxed for s in b.stages]
    assert close([s.optimum for s in a.stages], [s.optimum for s in b.stages], 1.0, 1e-8)
    assert close(a.solution.J_r, b.solution.J_r, 1.0, 1e-8)
    ev = assert_exact(m, b.solution)
    for s in b.stages:
        assert ev.J_c[s.cost] <= s.threshold + 1e-9
        assert_exact(m, s.solution, objective=str(s.cost))
    # The thresholded relaxation with a slack agrees too.
    if case != "feasible":
        a = solve_lexicographic(m, kappa=kap, on_infeasible="relax", slack=0.05)
        b = solve_lexicographic(
            m, kappa=kap, on_infeasible="relax", slack=0.05, backend="decomposition"
        )
        assert close(a.solution.J_r, b.solution.J_r, 1.0, 1e-8)
        assert close([s.threshold for s in a.stages], [s.threshold for s in b.stages], 1.0, 1e-8)


def test_lexicographic_decomposition_hand_example_support_and_raise():
    m = hand_example()
    for order, J_r in (([0, 1], 7 / 4), ([1, 0], 5 / 4)):
        res = solve_lexicographic(m, order=order, on_infeasible="relax", backend="decomposition")
        assert close(res.solution.J_r, J_r, 1.0, 1e-9)
    with pytest.raises(InfeasibleError) as err:
        solve_lexicographic(m, order=[0, 1], backend="decomposition")
    assert "stage 2" in str(err.value) and close(err.value.least_value, 1.5, 1.0, 1e-9)
    m = garnet(20, 3, 3, K=3, gamma=0.9, rng=5)
    rng = np.random.default_rng(4)
    mask = rng.random((m.S, m.A)) < 0.6
    mask[np.arange(m.S), rng.integers(0, m.A, m.S)] = True
    kap = lex_cases(m)["tight"]
    a = solve_lexicographic(m, kappa=kap, on_infeasible="relax", restrict=Support(mask=mask))
    b = solve_lexicographic(
        m, kappa=kap, on_infeasible="relax", restrict=Support(mask=mask), backend="decomposition"
    )
    assert close(a.solution.J_r, b.solution.J_r, 1.0, 1e-8)
    assert np.all(b.policy[~mask] == 0)
    with pytest.raises(ValueError, match="backend"):
        solve_lexicographic(m, backend="simplex")


def test_lexicographic_decomposition_hold_tolerance_matters(monkeypatch):
    """Negative control: holding a relaxed stage loosely (1e-3 c_max / (1-gamma) instead of
    HOLD_RTOL) moves the answer away from the LP's exact optimal face."""
    import lexi_tabular.solvers.lexicographic as lex

    m = garnet(25, 4, 3, K=3, gamma=0.9, rng=0)
    kap = lex_cases(m)["relaxed"]
    a = solve_lexicographic(m, kappa=kap, on_infeasible="relax")
    monkeypatch.setattr(lex, "HOLD_RTOL", 1e-3)
    b = solve_lexicographic(m, kappa=kap, on_infeasible="relax", backend="decomposition")
    assert not close(a.solution.J_r, b.solution.J_r, 1.0, 1e-6)


# ---------------------------------------------------------------------- direct Clarabel
def test_direct_clarabel_agrees_with_cvxpy_and_highs():
    m, pi_b = kl_model()
    kap = np.array([0.97 * evaluate(m, pi_b).J_c[0]])
    for eps, cons in ((0.02, [np.inf]), (0.1, kap)):
        a = solve_cmdp(m, constraints=cons, restrict=KLBall(pi_b, eps), solver="CLARABEL")
        b = solve_cmdp(m, constraints=cons, restrict=KLBall(pi_b, eps), solver="CVXPY:CLARABEL")
        assert a.solver == "CLARABEL" and b.solver == "CVXPY:CLARABEL"
        assert close(a.objective, b.objective, 1.0, 1e-8)
        assert close(a.duals.kl, b.duals.kl, 1.0, 1e-4)
        assert close(a.duals.cost, b.duals.cost, 1.0, 1e-4)
        assert close(a.duals.value, b.duals.value, 1.0, 1e-5)
        assert_exact(m, a, kappa=cons)
    # The LP through Clarabel's own API: HiGHS's values and duals.
    c = solve_cmdp(m, constraints=kap, solver="CLARABEL")
    h = solve_cmdp(m, constraints=kap)
    assert c.solver == "CLARABEL"
    assert close(c.objective, h.objective, 1.0, 1e-8)
    assert close(c.duals.cost, h.duals.cost, 1e-2, 1e-6)
    assert close(c.duals.value, h.duals.value, 1.0, 1e-7)
    with pytest.raises(InfeasibleError):
        solve_cmdp(m, constraints=[0.5 * kap[0]], restrict=KLBall(pi_b, 1e-3))


# ---------------------------------------------------------------------- sweeps
def test_sweep_reuses_the_program_and_equals_fresh_solves():
    from lexi_tabular.solvers import ColumnPool, OccupancyProgram

    m = model(S=20, A=4, K=2, gamma=0.9, seed=13)
    inf = np.full(2, np.inf)
    lo = solve_cmdp(m, maximize=0, constraints=inf).objective
    hi = solve_cmdp(m, constraints=inf).J_c[0]
    # Away from kappa = hi, where the multiplier is not unique (any value in an interval).
    ks = np.concatenate(
        [np.linspace(lo + 1e-3, hi - 1e-3, 11), [hi + 0.1, lo - 0.1, 0.4 * lo + 0.6 * hi]]
    )
    prog = OccupancyProgram(m)
    pool = ColumnPool(m)
    for k in ks:
        kap = [k, np.inf]
        try:
            fresh = solve_cmdp(m, constraints=kap)
        except InfeasibleError as exc:
            with pytest.raises(InfeasibleError) as err:
                prog.solve(kap)
            assert close(err.value.least_value, exc.least_value, 1.0, 1e-8)
            continue
        warm = prog.solve(kap)
        cg = solve_cmdp(m, constraints=kap, backend="decomposition", program=pool)
        for sol in (warm, cg):
            assert close(sol.objective, fresh.objective, 1.0, 1e-9)
            assert close(sol.J_c, fresh.J_c, 1.0, 1e-8)
            assert close(sol.duals.cost, fresh.duals.cost, 1e-3, 1e-7)
        assert close(warm.duals.value, fresh.duals.value, 1.0, 1e-8)
        assert_exact(m, warm, kappa=kap)
    # One HiGHS model per objective and constraint matrix: the reward sweep reused one.
    assert sum(1 for key in prog._highs_cache if key[0] == (-prog.c[0]).tobytes()) <= 1
    assert len(prog._highs_cache) <= 3
    # A program of another model is refused.
    with pytest.raises(ValueError, match="another model"):
        solve_cmdp(model(S=20, A=4, K=2, seed=1), program=prog)


# ---------------------------------------------------------------------- backend="auto"
def test_auto_backend_rule_is_logged_and_follows_size_sparsity_and_restriction(monkeypatch, caplog):
    import logging

    from lexi_tabular.solvers import ColumnPool, OccupancyProgram, base
    from lexi_tabular.solvers.base import choose_backend

    m_dense = model(S=20, A=4, K=1, seed=3)
    m_sparse = model(S=20, A=4, K=1, seed=3, sparse=True)
    pi_b = uniform_policy(m_dense)
    # the measured rule: sparse P with at least AUTO_DECOMPOSITION_STATES states
    assert choose_backend("auto", m_sparse) == "lp"  # 20 states: small
    monkeypatch.setattr(base, "AUTO_DECOMPOSITION_STATES", 20)
    with caplog.at_level(logging.INFO, logger="lexi_tabular.solvers"):
        assert choose_backend("auto", m_sparse) == "decomposition"
    assert "decomposition" in caplog.text and "S = 20" in caplog.text
    assert choose_backend("auto", m_dense) == "lp"
    assert choose_backend("auto", m_sparse, KLBall(pi_b, 0.1)) == "lp"
    assert choose_backend("auto", m_sparse, solver="CLARABEL") == "lp"
    assert choose_backend("auto", m_sparse, program=OccupancyProgram(m_sparse)) == "lp"
    assert choose_backend("lp", m_sparse) == "lp"
    assert choose_backend("auto", m_dense, program=ColumnPool(m_dense)) == "decomposition"
    with pytest.raises(ValueError, match="backend"):
        choose_backend("fastest", m_sparse)
    # the default goes through the rule, and both backends give the same optimum
    kap = binding_kappa(m_sparse)
    auto = solve_cmdp(m_sparse, constraints=kap)
    lp = solve_cmdp(m_sparse, constraints=kap, backend="lp")
    assert auto.solver == "column generation" and lp.solver == "HIGHS"
    assert close(auto.J_r, lp.J_r, 1.0, 1e-8)
    lex = solve_lexicographic(m_sparse, kappa=kap, on_infeasible="relax")
    assert lex.solution.solver == "column generation"
    assert close(lex.solution.J_r, lp.J_r, 1.0, 1e-8)
