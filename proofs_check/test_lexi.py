"""The algorithm-behaviour checks (alg.fixed_point, alg.phase_order, alg.no_safety_drift)
have power: each reports a violation on a deliberately wrong input and none on a right one."""

from __future__ import annotations

import numpy as np

import lexi_tabular.evaluation as ev
from lexi_tabular.algorithms import iql_policy
from proofs_check.checks import lexi


def _binding():
    return next(i for i in lexi.fixed_point_instances() if i.name.endswith("binding"))


def test_fixed_point_check_accepts_the_optimum_and_rejects_a_wrong_policy():
    inst = _binding()
    ref = lexi.reference(inst)
    gap, viol = lexi.fixed_point_gap(inst, ref.policy)
    assert gap <= 1e-8 and viol <= 1e-8
    # reward-only IQL (lambda = 0): a binding constraint is violated
    gap, viol = lexi.fixed_point_gap(inst, iql_policy(inst.m, inst.pi_b, xi=0.999, beta_r=100))
    assert viol > lexi.FP_TOL
    # the behaviour policy itself is feasible here but far from optimal in J_r
    gap, _ = lexi.fixed_point_gap(inst, inst.pi_b)
    assert gap > lexi.FP_TOL


def test_closed_form_limit_is_lexisafe_tabulars_own_step():
    inst = _binding()
    pi, lam, _ = lexi.limit_policy(inst, "paper", "closed_form", "dataset_value")
    np.testing.assert_allclose(pi.sum(axis=1), 1.0)
    assert (pi[inst.pi_b == 0] == 0).all()  # AWR stays on the behaviour support


def test_phase_order_check_on_synthetic_trajectories():
    kappa = np.array([1.0, 1.0])
    t = np.arange(30.0)
    # well ordered: c0 falls below 1 at t=10, then c1 falls, then reward rises
    c0 = np.maximum(2.0 - t / 10, 0.5)
    c1 = np.where(t < 10, 2.0, np.maximum(2.0 - (t - 10) / 10, 0.5))
    jr = np.where(t < 20, 0.0, t - 20)
    good = lexi.phase_order_violation(np.stack([c0, c1], 1), jr, kappa)
    assert all(p["ok"] for p in good), good
    # the reward moves from the start: phase 1's report fails
    bad = lexi.phase_order_violation(np.stack([c0, c1], 1), t, kappa)
    assert not bad[1]["ok"] and bad[0]["ok"]
    # a cost that never meets its threshold fails
    never = lexi.phase_order_violation(np.stack([c0 + 5, c1], 1), jr, kappa)
    assert never[0]["t"] is None and not never[0]["ok"]


def test_safety_drift_check_on_synthetic_trajectories():
    kappa = np.array([1.0])
    t = np.arange(60.0)
    settle = np.maximum(2.0 - t / 10, 0.8)[:, None]
    rep = lexi.safety_drift(settle, kappa)
    assert rep[0]["t"] == 10 and rep[0]["drift"] <= 0
    drifting = settle.copy()
    drifting[40:] = 1.3  # converged, then drifts above kappa
    rep = lexi.safety_drift(drifting, kappa)
    assert rep[0]["drift"] > 0.29
    # a brief dip below kappa shorter than the window is not convergence
    blip = np.full((30, 1), 2.0)
    blip[5:8] = 0.5
    assert lexi.safety_drift(blip, kappa)[0]["t"] is None


def test_drift_check_catches_a_mutated_policy_step(monkeypatch):
    """Flip the sign of the cost penalty in the reward step (the printed lambda_update
    sign): a trajectory that stayed safe with the intended step now drifts or never
    converges."""
    import lexi_tabular.algorithms.lexisafe as alg_mod

    inst = lexi.trajectory_instances()[1]
    Jc, _, _ = lexi.trajectory(inst, "intended", "dataset_value")
    tol = lexi.DRIFT_TOL * lexi._scale(inst.m)[1]
    rep = lexi.safety_drift(Jc, inst.kappa)
    assert all(d["t"] is not None and d["drift"] <= tol for d in rep)
    real = alg_mod.policy_weights

    def mutated(phase, **kw):
        if phase == "reward" and kw.get("lam") is not None:
            kw["lam"] = -np.asarray(kw["lam"])
        return real(phase, **kw)

    monkeypatch.setattr(alg_mod, "policy_weights", mutated)
    lexi.trajectory.cache_clear()
    try:
        Jc_bad, _, _ = lexi.trajectory(inst, "intended", "dataset_value")
    finally:
        lexi.trajectory.cache_clear()
    rep = lexi.safety_drift(Jc_bad, inst.kappa)
    assert any(d["t"] is None or d["drift"] > tol for d in rep), rep
    assert not np.allclose(Jc_bad, Jc)


def test_trajectories_are_exact_evaluations():
    inst = lexi.trajectory_instances()[2]
    Jc, Jr, _ = lexi.trajectory(inst, "intended", "policy_exact")
    v = ev.evaluate(inst.m, inst.pi_b)
    np.testing.assert_allclose(Jc[0], v.J_c)
    assert Jr[0] == v.J_r
