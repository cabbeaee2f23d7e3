"""Column generation's new mechanisms (``lexi_tabular.solvers.decomposition``): dual
stabilisation (Wentges smoothing), the warm-started solves of ``solvers.linear``, and the
progress log. Each gives the LP's optimum to the tolerances tests/test_solvers.py holds the
decomposition backend to (objective 1e-9, multipliers 1e-6, flow duals 1e-7), and each
check is shown to fail on a broken input (the negative controls).
"""

from __future__ import annotations

import logging

import numpy as np
import pytest
import scipy.sparse.linalg as spla

from lexi_tabular.evaluation import evaluate_nu, occupancy, policy_transition
from lexi_tabular.generators import garnet
from lexi_tabular.solvers import (
    ColumnPool,
    Support,
    decomposition,
    linear,
    solve_cmdp,
    solve_lexicographic,
)
from lexi_tabular.solvers.lexicographic import HeldRowStages, run_stages


def close(a, b, scale: float, rtol: float) -> bool:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return bool(np.all(np.abs(a - b) <= rtol * np.maximum(np.maximum(abs(a), abs(b)), scale)))


def kappa_between(m, frac: float) -> np.ndarray:
    inf = np.full(m.K, np.inf)
    lo = np.array(
        [solve_cmdp(m, maximize=j, constraints=inf, backend="lp").objective for j in range(m.K)]
    )
    return lo + frac * (solve_cmdp(m, constraints=inf, backend="lp").J_c - lo)


def differences(a, b) -> list[str]:
    """What differs between two solutions beyond test_solvers' decomposition tolerances."""
    out = []
    if not close(a.objective, b.objective, 1.0, 1e-9):
        out.append(f"objective {a.objective} != {b.objective}")
    if not close(a.duals.cost, b.duals.cost, 1e-3, 1e-6):
        out.append(f"lambda {a.duals.cost} != {b.duals.cost}")
    if not close(a.duals.value, b.duals.value, 1.0, 1e-7):
        out.append("flow duals differ")
    return out


# ---------------------------------------------------------------------- smoothing
@pytest.mark.parametrize("smoothing", [0.0, 0.5, 0.8])
@pytest.mark.parametrize("seed, K, sparse", [(0, 1, False), (1, 2, True), (2, 3, True)])
def test_stabilised_pricing_gives_the_lp_optimum(seed, K, sparse, smoothing):
    """Joint constraints (K = 3 at 0.8 of each cost's range: jointly feasible)."""
    m = garnet(40, 4, 3, K=K, gamma=0.9, rng=seed, sparse=sparse)
    kap = kappa_between(m, 0.4 if K < 3 else 0.8)
    lp = solve_cmdp(m, constraints=kap, backend="lp")
    pool = ColumnPool(m, smoothing=smoothing)
    cg = solve_cmdp(m, constraints=kap, backend="decomposition", program=pool)
    assert differences(lp, cg) == []
    if smoothing == 0:
        assert cg.info["smoothed_rounds"] == 0


@pytest.mark.parametrize("case", ["feasible", "relaxed"])
def test_stabilised_lexicographic_stages_agree_with_the_lp(case):
    """K = 3 (relaxed: every stage held on its optimum by a master row)."""
    m = garnet(60, 4, 3, K=3, gamma=0.95, rng=3, sparse=True)
    kap = kappa_between(m, 0.5) if case == "feasible" else kappa_between(m, 0.0) - 0.1
    lp = solve_lexicographic(m, kappa=kap, on_infeasible="relax", backend="lp")
    for smoothing in (0.0, 0.5):
        pool = ColumnPool(m, smoothing=smoothing)
        cg = run_stages(m, HeldRowStages(m, None, pool=pool), (0, 1, 2), kap, 0.0, "relax")
        assert close([s.optimum for s in cg.stages], [s.optimum for s in lp.stages], 1.0, 1e-8)
        assert close(cg.solution.J_r, lp.solution.J_r, 1.0, 1e-8)


def test_smoothing_is_used_and_cuts_the_tail():
    """The mechanism is active: on a K = 3 lexicographic solve (every stage feasible) that
    plain column generation finishes in 55 rounds, smoothing prices most rounds at
    stabilised duals and needs fewer, at the same optimum (benchmarks/README.md: 102 -> 76
    rounds at S = 10^4)."""
    m = garnet(200, 4, 3, K=3, gamma=0.95, rng=0, sparse=True)
    kap = kappa_between(m, 0.5)
    runs = {}
    for smoothing in (0.0, 0.5):
        stages = HeldRowStages(m, None, pool=ColumnPool(m, smoothing=smoothing))
        runs[smoothing] = run_stages(m, stages, (0, 1, 2), kap, 0.0, "relax").solution
    plain, smooth = runs[0.0], runs[0.5]
    assert differences(plain, smooth) == []
    assert smooth.info["smoothed_rounds"] > smooth.info["rounds"] // 2
    assert smooth.info["rounds_total"] < plain.info["rounds_total"]


def test_negative_control_the_agreement_check_sees_a_small_error():
    """The agreement check has the resolution to see a threshold moved by 1e-7 (relative),
    and a pool stopped early (tol = 1e-2)."""
    m = garnet(40, 4, 3, K=2, gamma=0.9, rng=1, sparse=True)
    kap = kappa_between(m, 0.4)
    lp = solve_cmdp(m, constraints=kap, backend="lp")
    moved = solve_cmdp(m, constraints=kap * (1 + 1e-7), program=ColumnPool(m))
    assert differences(lp, moved) != []
    early = solve_cmdp(m, constraints=kap, program=ColumnPool(m, tol=1e-2))
    assert differences(lp, early) != []


def test_support_restriction_with_smoothing():
    m = garnet(40, 4, 3, K=1, gamma=0.9, rng=4, sparse=True)
    rng = np.random.default_rng(0)
    mask = rng.random((m.S, m.A)) < 0.6
    mask[np.arange(m.S), rng.integers(0, m.A, m.S)] = True
    kap = kappa_between(m, 0.5)
    lp = solve_cmdp(m, constraints=kap, restrict=Support(mask=mask), backend="lp")
    cg = solve_cmdp(m, constraints=kap, restrict=Support(mask=mask), backend="decomposition")
    assert close(lp.objective, cg.objective, 1.0, 1e-9)
    assert np.all(cg.policy[~mask] == 0)


def test_bad_smoothing_is_refused():
    m = garnet(10, 2, 2, K=1, rng=0)
    with pytest.raises(ValueError, match="smoothing"):
        ColumnPool(m, smoothing=1.0)


# ---------------------------------------------------------------------- the solves
def test_fast_solves_agree_with_evaluation_solves():
    """The pool's own warm-started solves give what evaluation.py's give (and so the same
    optimum as its old path, fast_solves=False)."""
    m = garnet(400, 4, 3, K=2, gamma=0.95, rng=5, sparse=True)  # S > DENSE_STATES: Krylov
    kap = kappa_between(m, 0.4)
    new = solve_cmdp(m, constraints=kap, program=ColumnPool(m))
    old = solve_cmdp(m, constraints=kap, program=ColumnPool(m, smoothing=0.0, fast_solves=False))
    assert differences(old, new) == []


@pytest.mark.parametrize("S", [50, 400])
def test_policy_systems_match_evaluation(S):
    """``P_pi`` from P's index arrays and by row selection equals evaluation.py's, and the
    solves (dense LU at S = 50, BiCGSTAB at S = 400, warm-started or not) give its values
    and occupancies to 1e-10."""
    m = garnet(S, 4, 3, K=1, gamma=0.95, rng=6, sparse=True)
    T = linear.Transitions(m)
    rng = np.random.default_rng(1)
    pi = rng.dirichlet(np.ones(m.A), size=m.S)
    a = rng.integers(0, m.A, m.S)
    det = np.eye(m.A)[a]
    for system, policy in ((T.system(pi=pi), pi), (T.system(actions=a), det)):
        P_ref = policy_transition(m, policy)
        x = rng.random(m.S)
        assert np.allclose(system.P_pi @ x, P_ref @ x, rtol=0, atol=1e-14)
        V_ref, _ = evaluate_nu(m, policy, m.r)
        b = np.sum(policy * m.r, axis=1)
        for x0 in (None, V_ref + 0.1):
            assert np.allclose(system.solve(b, x0=x0), V_ref, rtol=0, atol=1e-10)
        d_ref = occupancy(m, policy).sum(axis=1)
        d = system.solve((1 - m.gamma) * m.d0, transpose=True)
        assert np.allclose(d, d_ref, rtol=0, atol=1e-12)


def test_a_failing_krylov_solver_falls_back(monkeypatch):
    """Negative control for the residual check: a BiCGSTAB that returns garbage is caught
    by the true residual, and GMRES (then a sparse LU) gives the right answer."""
    m = garnet(400, 4, 3, K=1, gamma=0.95, rng=7, sparse=True)
    pi = np.full((m.S, m.A), 1.0 / m.A)
    V_ref, _ = evaluate_nu(m, pi, m.r)
    b = np.sum(pi * m.r, axis=1)
    system = linear.Transitions(m).system(pi=pi)
    monkeypatch.setattr(spla, "bicgstab", lambda op, b, **kw: (np.zeros_like(b), 0))
    garbage = np.zeros_like(b)
    assert np.linalg.norm(b - system._ops[False] @ garbage) > linear.SOLVE_RTOL * np.linalg.norm(b)
    assert np.allclose(system.solve(b), V_ref, rtol=0, atol=1e-10)
    monkeypatch.setattr(spla, "gmres", lambda op, b, **kw: (np.zeros_like(b), 0))
    assert np.allclose(system.solve(b), V_ref, rtol=0, atol=1e-10)  # the sparse LU


# ---------------------------------------------------------------------- progress log
def test_long_solves_log_rounds_and_the_bound_gap(monkeypatch, caplog):
    m = garnet(40, 4, 3, K=2, gamma=0.9, rng=1, sparse=True)
    kap = kappa_between(m, 0.4)
    monkeypatch.setattr(decomposition, "LOG_AFTER_S", 0.0)
    with caplog.at_level(logging.INFO, logger="lexi_tabular.solvers"):
        sol = solve_cmdp(m, constraints=kap, backend="decomposition")
    lines = [r.getMessage() for r in caplog.records if "column generation" in r.getMessage()]
    assert any("round" in x and "master" in x and "gap" in x and "bound" in x for x in lines)
    assert any(f"optimal after {sol.info['rounds']} rounds" in x for x in lines)
    # negative control: a short solve stays below INFO
    caplog.clear()
    monkeypatch.setattr(decomposition, "LOG_AFTER_S", 1e9)
    with caplog.at_level(logging.INFO, logger="lexi_tabular.solvers"):
        solve_cmdp(m, constraints=kap, backend="decomposition")
    assert not any("column generation" in r.getMessage() for r in caplog.records)
