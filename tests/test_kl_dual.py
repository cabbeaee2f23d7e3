"""The KLBall optimum by its Lagrangian dual (``lexi_tabular.solvers.kl_dual``), checked
against the Clarabel exponential-cone program, closed forms and limits.

Tolerances, fixed from what each method guarantees: the dual stops at a duality-gap bound
of 1e-9 of the value scale, Clarabel at 1e-10 feasibility / gap tolerances on the scaled
program (in practice ~1e-8 of the value and ~1e-5 relative in the KL multiplier,
tests/test_solvers.py), so values must agree to ``VALUE_RTOL = 1e-6`` of ``r_max / (1 -
gamma)`` and multipliers to ``MULT_TOL = 1e-4``, *relative above 1 and absolute below*:
``|a - b| <= 1e-4 * max(|a|, |b|, 1)``. Each property test has a negative control: the
same check run on a deliberately broken input, asserted to fail.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from lexi_tabular.cmdp import TabularCMDP
from lexi_tabular.errors import InfeasibleError
from lexi_tabular.evaluation import evaluate
from lexi_tabular.generators import garnet
from lexi_tabular.solvers import (
    KLBall,
    SolverInaccurateWarning,
    Support,
    occupancy_kl,
    solve_cmdp,
    solve_lexicographic,
)
from lexi_tabular.solvers.base import KL_DUAL_KL_RTOL, KL_DUAL_RTOL
from lexi_tabular.solvers.kl_dual import KLDual, solve_kl_dual
from lexi_tabular.strategies import cmdp_with_policy

VALUE_RTOL = 1e-6
MULT_TOL = 1e-4


def mult_close(a, b) -> bool:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return bool(np.all(np.abs(a - b) <= MULT_TOL * np.maximum(np.maximum(abs(a), abs(b)), 1.0)))


def disagreements(m: TabularCMDP, pi_b, eps: float, kap) -> list[str]:
    """What differs between the dual path (the default) and the cone program; [] if they
    agree to the module's tolerances (both infeasible counts as agreement, with the same
    least value and constraint)."""
    scale = max(m.r_max, 1e-12) / (1 - m.gamma)
    ball = KLBall(pi_b, eps)
    out = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SolverInaccurateWarning)
        try:
            a = solve_cmdp(m, constraints=kap, restrict=ball)
        except InfeasibleError as exc:
            a = exc
        try:
            b = solve_cmdp(m, constraints=kap, restrict=ball, solver="CLARABEL")
        except InfeasibleError as exc:
            b = exc
    if isinstance(a, InfeasibleError) or isinstance(b, InfeasibleError):
        if not (isinstance(a, InfeasibleError) and isinstance(b, InfeasibleError)):
            return [f"one path infeasible: dual {a!r}, cone {b!r}"]
        if a.constraint != b.constraint:
            out.append(f"constraint {a.constraint} != {b.constraint}")
        if abs(a.least_value - b.least_value) > VALUE_RTOL * scale:
            out.append(f"least value {a.least_value} != {b.least_value}")
        return out
    assert a.tried[0] == "KL dual" and b.solver in ("CLARABEL", "CVXPY:CLARABEL")
    if a.solver != "KL dual" and not constant_objective(m, pi_b):
        out.append(f"the dual fell back to {a.solver} on a non-degenerate program")
    if abs(a.J_r - b.J_r) > VALUE_RTOL * scale:
        out.append(f"J_r {a.J_r} != {b.J_r}")
    if not mult_close(a.duals.kl, b.duals.kl):
        out.append(f"eta {a.duals.kl} != {b.duals.kl}")
    if not mult_close(a.duals.cost, b.duals.cost):
        out.append(f"lambda {a.duals.cost} != {b.duals.cost}")
    return out


def constant_objective(m: TabularCMDP, pi_b) -> bool:
    """``r`` is one value on pi_b's support: every policy in the ball earns the same, a pure
    feasibility problem whose dual has no unique limit (the module doc's fallback case)."""
    r = m.r[pi_b > 0]
    return bool(r.max() == r.min())


def kl_model(seed: int = 8):
    m = garnet(10, 3, 3, K=1, gamma=0.9, rng=seed)
    pi_b = np.random.default_rng(3).dirichlet(np.ones(m.A), size=m.S)
    return m, pi_b


# ---------------------------------------------------------------------- against the cone program
_KW = dict(min_S=2, max_S=4, min_A=2, max_A=3, min_K=0, max_K=1, max_gamma=0.9)


@st.composite
def kl_programs(draw):
    """``(m, pi_b, eps, kappa)``: a small model from ``lexi_tabular.strategies`` (pi_b with
    every action at least 5 %: with zeros the cone program often fails on the cone's
    boundary, so a support restriction is tested on its own below), its rewards and costs mixed
    with a fixed random table
    (weight 5-50 %: hypothesis shrinks towards constant signals, whose duals are not unique),
    a budget of 0.005-0.5 nats, and for K = 1 a threshold ``lo + frac (hi - lo)`` between the
    ball's least cost ``lo`` and its reward optimum's ``hi`` (Clarabel): below ``lo``
    infeasible, above ``hi`` slack, between binding, and at least 5-10 % of the range from
    either end: a thinner slab has no Slater point to bound the multiplier, and ``kappa = hi``
    is weakly active (zero multiplier on a binding row), where the dual multipliers are not
    unique and both methods can fail (the cone program reports such programs infeasible).
    When ``hi - lo`` is below 1e-3 / (1 - gamma) (reward and cost pull the same way) the
    row is dropped: every threshold in that range is one of these degenerate cases."""
    m, pi_b = draw(cmdp_with_policy(min_prob=0.05, **_KW))
    mix = draw(st.floats(0.05, 0.5))
    u = np.random.default_rng(m.S * 10 + m.A).random((1 + m.K, m.S, m.A))
    m = m.replace(r=(1 - mix) * m.r + mix * u[0], c=(1 - mix) * m.c + mix * u[1:])
    eps = draw(st.floats(0.005, 0.5))
    if m.K == 0:
        return m, pi_b, eps, np.zeros(0)
    frac = draw(st.one_of(st.floats(-0.3, -0.05), st.floats(0.05, 0.9), st.floats(1.1, 1.3)))
    ball = KLBall(pi_b, eps)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SolverInaccurateWarning)
        lo = solve_cmdp(m, maximize=0, constraints=[np.inf], restrict=ball, solver="CLARABEL")
        hi = solve_cmdp(m, constraints=[np.inf], restrict=ball, solver="CLARABEL").J_c[0]
    if hi - lo.objective <= 1e-3 / (1 - m.gamma):  # the cost does not trade off: no row
        return m, pi_b, eps, np.array([np.inf])
    return m, pi_b, eps, np.array([lo.objective + frac * (hi - lo.objective)])


@settings(max_examples=30)
@given(case=kl_programs())
@example(case=(*kl_model(), 0.1, 0.97 * evaluate(*kl_model()).J_c)).via("test_solvers' ball")
def test_dual_agrees_with_the_cone_program(case):
    """Value to 1e-6 of r_max / (1 - gamma); eta and lambda to 1e-4 (relative or absolute)."""
    assert disagreements(*case) == []


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("gamma", [0.5, 0.95])
def test_dual_agrees_with_the_cone_program_on_binding_costs(seed, gamma):
    """Garnets with K = 2 thresholds half way between each cost's least value in the ball
    and the ball's reward optimum's (both rows bind, lambda > 0), the same tolerances."""
    m = garnet(8, 3, 3, K=2, gamma=gamma, rng=seed)
    pi_b = np.random.default_rng(seed).dirichlet(np.ones(3), size=8)
    ball = KLBall(pi_b, 0.05)
    inf = np.full(2, np.inf)
    lo = [solve_cmdp(m, maximize=j, constraints=inf, restrict=ball).objective for j in range(2)]
    kap = 0.5 * (np.array(lo) + solve_cmdp(m, constraints=inf, restrict=ball).J_c)
    assert disagreements(m, pi_b, 0.05, kap) == []
    assert np.all(solve_cmdp(m, constraints=kap, restrict=ball).duals.cost > 0)


def test_a_behaviour_policy_with_zeros_restricts_the_support():
    """pi_b = 0 on some pairs (excluded from the ball): the dual agrees with the cone
    program, and the optimal policy is 0 there."""
    m, pi_b = kl_model(seed=4)
    pi_b = np.where(np.random.default_rng(5).random(pi_b.shape) < 0.3, 0.0, pi_b)
    pi_b[np.arange(m.S), np.argmax(pi_b, axis=1)] += 0.1
    pi_b /= pi_b.sum(axis=1, keepdims=True)
    assert (pi_b == 0).any()
    kap = 0.97 * evaluate(m, pi_b).J_c
    assert disagreements(m, pi_b, 0.1, kap) == []
    assert np.all(solve_cmdp(m, constraints=kap, restrict=KLBall(pi_b, 0.1)).policy[pi_b == 0] == 0)


def test_negative_control_a_wrong_temperature_unit_disagrees(monkeypatch):
    """The agreement check fails when the temperature is eta instead of eta (1 - gamma)."""
    m, pi_b = kl_model()
    kap = 0.97 * evaluate(m, pi_b).J_c
    assert disagreements(m, pi_b, 0.1, kap) == []
    monkeypatch.setattr(KLDual, "temperature", lambda self, eta: eta)
    # With tau = eta the dual value g is not the Lagrangian's: its gap never closes, so the
    # mutated dual either reports a wrong eta or gives up (and falls back): both disagree.
    assert disagreements(m, pi_b, 0.1, kap) != []


# ---------------------------------------------------------------------- closed forms
def one_state(gamma: float = 0.9) -> TabularCMDP:
    """One state looping on itself, two actions with rewards (1, 0): ``d_s = 1``, so
    ``KL_occ = KL(pi || pi_b)`` and ``J_r = p / (1 - gamma)`` for ``p = pi(a0)``."""
    return TabularCMDP(
        P=np.ones((1, 2, 1)), r=np.array([[1.0, 0.0]]), c=np.zeros((0, 1, 2)), gamma=gamma, d0=[1.0]
    )


ONE_STATE_EPS = 0.75 * np.log(1.5) - 0.25 * np.log(2.0)  # KL((3/4, 1/4) || (1/2, 1/2))


def one_state_errors(gamma: float, eta_found: float, p: float, J_r: float, V: float) -> list:
    """What misses the closed form: p = 3/4 = sigmoid(1 / tau), tau = 1 / log 3,
    eta = tau / (1 - gamma), J_r = (3/4) / (1 - gamma), V = J_r - eta eps. Tolerances from
    the dual's guarantee: J_r within KL_DUAL_RTOL of the value scale plus eta times the KL
    slack it allows (KL_DUAL_KL_RTOL eps); p within that over 1 / (1 - gamma); eta 1e-6."""
    eta = 1.0 / (np.log(3.0) * (1 - gamma))
    tol_J = KL_DUAL_RTOL / (1 - gamma) + eta * KL_DUAL_KL_RTOL * ONE_STATE_EPS
    errors = []
    if abs(p - 0.75) > tol_J * (1 - gamma):
        errors.append(f"p = {p}")
    if abs(J_r - 0.75 / (1 - gamma)) > tol_J:
        errors.append(f"J_r = {J_r}")
    if abs(eta_found - eta) > 1e-6 * eta:
        errors.append(f"eta = {eta_found}, not {eta}")
    if abs(V - (0.75 / (1 - gamma) - eta * ONE_STATE_EPS)) > tol_J + 1e-6 * eta * ONE_STATE_EPS:
        errors.append(f"V = {V}")
    return errors


@pytest.mark.parametrize("gamma", [0.0, 0.5, 0.9])
def test_one_state_closed_form(gamma):
    """pi_b uniform and eps = KL((3/4, 1/4) || (1/2, 1/2)): the optimum is p = 3/4."""
    m = one_state(gamma)
    ball = KLBall(np.full((1, 2), 0.5), ONE_STATE_EPS)
    sol = solve_cmdp(m, restrict=ball)
    assert sol.solver == "KL dual" and sol.status == "optimal"
    assert abs(sol.info["temperature"] - 1.0 / np.log(3.0)) <= 1e-6 / np.log(3.0)
    args = (sol.duals.kl, sol.policy[0, 0], sol.J_r, sol.duals.value[0])
    assert one_state_errors(gamma, *args) == []


def test_negative_control_one_state_wrong_temperature(monkeypatch):
    """The closed-form check fails on the eta-instead-of-eta(1-gamma) mutation: the mutated
    dual (run without the Clarabel fallback) gives up or misses the closed form."""
    m = one_state(0.9)
    monkeypatch.setattr(KLDual, "temperature", lambda self, eta: eta)
    dual = KLDual(m, KLBall(np.full((1, 2), 0.5), ONE_STATE_EPS), "reward", {})
    try:
        pt, _ = dual.run()
    except Exception as exc:  # the dual's own no-convergence
        assert "Newton" in str(exc) or "no progress" in str(exc) or "line search" in str(exc)
        return
    assert one_state_errors(0.9, pt.eta, pt.pi[0, 0], pt.J_f, pt.V[0]) != []


# ---------------------------------------------------------------------- the dual's derivatives
def test_gradient_and_hessian_match_finite_differences():
    """The exact Hessian (advantage covariances under the occupancy) and the gradient
    (``eps - KL``, ``kappa - J_c``) against central differences, step 1e-5: 1e-5 relative."""
    m = garnet(12, 3, 3, K=2, gamma=0.9, rng=1)
    pi_b = np.random.default_rng(0).dirichlet(np.ones(3), size=12)
    dual = KLDual(m, KLBall(pi_b, 0.1), "reward", {0: 3.0, 1: 3.0})
    H, H_fd = hessians(dual, np.array([2.0, 0.3, 0.2]))
    assert np.allclose(H, H_fd, rtol=1e-5, atol=1e-7 * np.abs(H).max())


def hessians(dual: KLDual, theta: np.ndarray, h: float = 1e-5):
    def at(th):
        pt = dual.inner(float(th[0]), th[1:].copy(), None)
        dual.derivatives(pt)
        return pt

    pt = at(theta)
    H_fd = np.zeros((theta.size, theta.size))
    for i in range(theta.size):
        e = np.zeros(theta.size)
        e[i] = h
        H_fd[:, i] = (at(theta + e).grad - at(theta - e).grad) / (2 * h)
        g_fd = (at(theta + e).g - at(theta - e).g) / (2 * h)
        assert abs(g_fd - pt.grad[i]) <= 1e-6 * max(1.0, abs(pt.grad[i]))
    return pt.hess, H_fd


def test_negative_control_a_broken_hessian_fails_the_difference_check(monkeypatch):
    m = garnet(12, 3, 3, K=2, gamma=0.9, rng=1)
    pi_b = np.random.default_rng(0).dirichlet(np.ones(3), size=12)
    dual = KLDual(m, KLBall(pi_b, 0.1), "reward", {0: 3.0, 1: 3.0})
    exact = KLDual.derivatives

    def broken(self, pt):  # the (1 - gamma) factor of d tau / d eta dropped
        exact(self, pt)
        pt.hess[0, :] /= 1 - m.gamma
        pt.hess[:, 0] /= 1 - m.gamma

    monkeypatch.setattr(KLDual, "derivatives", broken)
    H, H_fd = hessians(dual, np.array([2.0, 0.3, 0.2]))
    assert not np.allclose(H, H_fd, rtol=1e-5, atol=1e-7 * np.abs(H).max())


# ---------------------------------------------------------------------- limits
def test_eps_to_zero_gives_the_behaviour_policy():
    """eps = 1e-10: J_r within the Pinsker bound r_max / (1 - gamma) sqrt(2 eps) of pi_b's,
    and pi within 1e-3 of pi_b; eps = 0: pi_b exactly, with an infinite KL multiplier."""
    m, pi_b = kl_model()
    ev_b = evaluate(m, pi_b)
    tiny = solve_cmdp(m, constraints=[np.inf], restrict=KLBall(pi_b, 1e-10))
    assert abs(tiny.J_r - ev_b.J_r) <= np.sqrt(2e-10) / (1 - m.gamma)
    assert np.abs(tiny.policy - pi_b).max() <= 1e-3
    assert occupancy_kl(tiny.occupancy, pi_b) <= 1e-10 * (1 + 1e-6)
    zero = solve_cmdp(m, constraints=[np.inf], restrict=KLBall(pi_b, 0.0))
    assert np.array_equal(zero.policy, pi_b) and zero.J_r == ev_b.J_r
    assert zero.duals.kl == np.inf
    # negative control: the same bound fails against another behaviour policy
    other = np.roll(pi_b, 1, axis=1)
    assert abs(tiny.J_r - evaluate(m, other).J_r) > np.sqrt(2e-10) / (1 - m.gamma)


def test_a_slack_ball_is_the_support_lp():
    """A budget above the support LP optimum's KL: the answer is that optimum, eta = 0 (K = 0
    by the dual at eta_floor, K = 1 by the Support LP)."""
    m, pi_b = kl_model()
    kap = [0.97 * evaluate(m, pi_b).J_c[0]]
    for cons in ([np.inf], kap):
        lp = solve_cmdp(m, constraints=cons, restrict=Support(pi_b=pi_b))
        kl = occupancy_kl(lp.occupancy, pi_b)
        sol = solve_cmdp(m, constraints=cons, restrict=KLBall(pi_b, kl + 1.0))
        assert sol.info["kl_slack"] and sol.duals.kl == 0.0
        assert abs(sol.J_r - lp.J_r) <= 1e-9 / (1 - m.gamma)
        assert mult_close(sol.duals.cost, lp.duals.cost)
        # negative control: a budget below that KL binds, and the value drops
        tight = solve_cmdp(m, constraints=cons, restrict=KLBall(pi_b, 0.5 * kl))
        assert not tight.info["kl_slack"] and tight.J_r < lp.J_r - 1e-6


# ---------------------------------------------------------------------- infeasible thresholds
def test_an_infeasible_threshold_names_the_constraint_and_least_value():
    """kappa below the least J_c the ball allows: InfeasibleError naming J_c[0], with that
    least value (the dual minimising J_c[0]; Clarabel's to 1e-6 of the value scale)."""
    m, pi_b = kl_model()
    ball = KLBall(pi_b, 1e-3)
    least = solve_kl_dual(m, ball, maximize=0, constraints=[np.inf]).objective
    cone = solve_cmdp(m, maximize=0, constraints=[np.inf], restrict=ball, solver="CLARABEL")
    assert abs(least - cone.objective) <= VALUE_RTOL / (1 - m.gamma)
    with pytest.raises(InfeasibleError) as err:
        solve_cmdp(m, constraints=[least - 0.01], restrict=ball)
    assert err.value.constraint == "J_c[0]"
    assert abs(err.value.least_value - least) <= 1e-9 / (1 - m.gamma)
    # negative control: just above the least value is feasible, and binds
    sol = solve_cmdp(m, constraints=[least + 0.01], restrict=ball)
    assert abs(sol.J_c[0] - (least + 0.01)) <= 1e-8


# ---------------------------------------------------------------------- lexicographic
def test_lexicographic_dual_stages_agree_with_the_cone_program():
    """K = 3, every stage feasible: the dual stage loop and the cone program's agree on each
    stage optimum and the final J_r to 1e-6 of the value scale."""
    m = garnet(15, 3, 3, K=3, gamma=0.9, rng=0)
    pi_b = np.random.default_rng(0).dirichlet(np.ones(3), size=15)
    ball = KLBall(pi_b, 0.1)
    inf = np.full(3, np.inf)
    lo = np.array(
        [solve_cmdp(m, maximize=j, constraints=inf, restrict=ball).objective for j in range(3)]
    )
    free = solve_cmdp(m, constraints=inf, restrict=ball).J_c
    kap = lo + 0.5 * (free - lo)
    a = solve_lexicographic(m, kappa=kap, restrict=ball)
    b = solve_lexicographic(m, kappa=kap, restrict=ball, solver="CLARABEL")
    assert a.solution.solver == "KL dual" and b.solution.solver == "CLARABEL"
    scale = VALUE_RTOL / (1 - m.gamma)
    assert np.allclose([s.optimum for s in a.stages], [s.optimum for s in b.stages], 0, scale)
    assert abs(a.solution.J_r - b.solution.J_r) <= scale
    # negative control: one stage's threshold moved by 1e-4 moves the answer beyond it
    kap2 = kap + np.array([0.0, 0.0, -1e-3])
    c = solve_lexicographic(m, kappa=kap2, restrict=ball)
    assert abs(c.solution.J_r - b.solution.J_r) > scale
