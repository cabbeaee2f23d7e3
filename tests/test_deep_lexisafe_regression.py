"""Regression of deep LexiSafe-SC and -MC (lexi_deep) against tabular LexiSafe
(``lexi_tabular.algorithms.lexisafe_tabular``) on the same small tabular dataset.

Setting, fixed up front: a garnet CMDP (A = 3, branching 3, gamma = 0.8), a dataset of
N = 100 S transitions drawn iid from the uniform behaviour policy's occupancy
(``sample_dataset(mode="iid")``), every (s, a) pair visited (checked). The tabular algorithm
runs on the dataset's empirical model with the empirical behaviour policy and data law
``d_sa = counts / N``; the deep one trains full-batch on the same rows with one-hot states.
Both final policies are evaluated exactly on the *true* CMDP.

Thresholds: ``kappa_j = C_hat_j - margin_j`` (C_hat the data's IQL cost value, so every
constraint binds and lam_j grows), ``nu_lam`` chosen so that lam_0 reaches 2 after T steps.

Semantics, matched as closely as the two implementations allow:

* critics: tabular critics are the exact IQL fixed point from iteration 0; the deep critics
  are first trained alone for CRITIC_STEPS full-batch steps (no policy step, no lam update),
  then keep training (at their fixed point) during the T LexiSafe steps;
* cost estimate (Alg. 1 line 9 / Alg. 2 line 9): tabular ``cost_estimate="dataset_value"``
  is ``sum_s d_s(s) V^c(s)``; the deep ``C_hat`` is the batch mean of ``V^c(s)``: the same
  number here because the batch is the whole dataset (with minibatches it is a noisy one);
* smoothing alpha: the deep default is 0.1, the tabular default 1; tabular SC ignores alpha
  (Algorithm 1 has no smoothing) while deep SC applies it, so SC runs use alpha = 1 in both
  and MC runs alpha = 0.1 in both (tabular C_hat is constant, so there it has no effect);
* lam: ``max(0, lam + nu_lam (C_tilde - kappa))`` every iteration in both; tabular MC
  updates lam_j just before cost step j, deep updates all lam_j before the cost phases:
  the same, since the cost phases do not read lam (``cost_phase_lagrange=False``);
* policy steps: tabular ``policy_step="closed_form"`` sets the policy to each phase's
  argmax, so its final policy is the reward-phase argmax ``pi ∝ pi_b exp(beta_r A^r -
  sum_j lam_j A^c_j)`` at the final lam. The deep ``sequential`` schedule (each cost phase
  for PHASE_STEPS Adam steps, the constraint being binding, then the reward phase) converges
  to the same argmax and is what is compared. The deep ``interleaved`` schedule (two Adam
  optimisers alternating on one theta each step) has no exact tabular counterpart: its
  stationary points are where the two normalised Adam steps cancel. It is measured (slow
  test) against the tabular closed form and the nearest tabular object, the fixed point
  ``pi ∝ pi_b (m_cost + m_reward)`` of equal-rate tabular gradient steps;
* twin critics (deep: min for the reward, max for costs) coincide at convergence.

Tolerances and budgets (stated before measuring):
- default run: S = 8; SC (K = 1) and MC (K = 2); CRITIC_STEPS = 400, T = 300, PHASE_STEPS =
  20; |Delta J_r| and |Delta J_c| divided by the value scale r_max / (1 - gamma) = 5 below
  J_TOL = 1e-2; final lam within LAM_RTOL = 1e-2 relative; max per-state total variation of
  the policies below TV_TOL = 3e-2. Negative control: the tabular policy at lam = 0 (the
  unconstrained reward argmax) is further than J_TOL in J_c.
- slow run (``-m slow``): S = 30; K = 1 and K = 3; CRITIC_STEPS = 800, T = 1000; the same
  tolerances; and the interleaved measurement with the loose bound INTERLEAVED_J_TOL = 0.1.

Measured (2-core CPU, float32): see ``lexi_deep/BENCHMARKS.md``; the tests print them (-s).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lexi_deep import LexiSafeConfig, ReplayBuffer, build_trainer, evaluate_tabular
from lexi_tabular.algorithms import lexisafe_tabular, policy_weights, tabular_iql
from lexi_tabular.data import sample_dataset
from lexi_tabular.evaluation import evaluate
from lexi_tabular.generators import garnet

torch.set_num_threads(1)

A, GAMMA, XI, BRANCHING = 3, 0.8, 0.7, 3
J_TOL, LAM_RTOL, TV_TOL = 1e-2, 1e-2, 3e-2
INTERLEAVED_J_TOL = 0.1
LAM_FINAL = 2.0
MARGINS = (0.3, 0.1, 0.2)
FAST = dict(S=8, critic_steps=400, T=300, phase_steps=20)
SLOW = dict(S=30, critic_steps=800, T=1000, phase_steps=50)


def _tv(p: np.ndarray, q: np.ndarray) -> float:
    return float((0.5 * np.abs(p - q).sum(1)).max())


def run_pair(S: int, K: int, critic_steps: int, T: int, phase_steps: int, schedule: str):
    """Tabular and deep LexiSafe on the same data; returns both results and the distances."""
    cmdp = garnet(S, A, BRANCHING, K=K, gamma=GAMMA, rng=5)
    ds = sample_dataset(cmdp, np.full((S, A), 1 / A), 100 * S, mode="iid", rng=6)
    em = ds.empirical_model()
    assert not em.unseen.any(), "precondition: every (s, a) pair is in the data"
    model = em.to_cmdp()
    pib, d_sa = em.pi_b_hat, em.counts / em.counts.sum()
    C_hat = np.array([d_sa.sum(1) @ tabular_iql(model, pib, nu=j, xi=XI).V for j in range(K)])
    kappa = C_hat - np.asarray(MARGINS[:K])
    nu_lam = LAM_FINAL / (T * MARGINS[0])
    alpha = 1.0 if K == 1 else 0.1
    tab = lexisafe_tabular(
        model, pib, kappa, true_model=cmdp, d_sa=d_sa, n_iter=T, lambda_lr=nu_lam,
        alpha=alpha, xi_reward=XI, xi_cost=XI, beta_r=1.0, beta_c=1.0, variant="intended",
        policy_step="closed_form",
    )  # fmt: skip
    cfg = LexiSafeConfig(
        batch_size=len(ds), hidden=32, n_layers=2, gamma=GAMMA, xi_reward=XI, xi_cost=XI,
        beta_r=1.0, beta_c=1.0, critic_lr=3e-3, actor_lr=3e-2, tau=0.1, kappa=tuple(kappa),
        lambda_lr=nu_lam, lambda_init=0.0, alpha=alpha, schedule=schedule,
        phase_steps=phase_steps, variant="intended", seed=0,
    )  # fmt: skip
    tr = build_trainer(cfg, obs_dim=S, action_dim=A, discrete=True, n_costs=K)
    batch = ReplayBuffer(ds).all()
    for _ in range(critic_steps):
        tr.critic_step(batch)
    for _ in range(T):
        tr.update(batch)
    deep = evaluate_tabular(tr, cmdp)
    scale = cmdp.r_bound / (1 - GAMMA) if np.isfinite(cmdp.r_bound) else 1 / (1 - GAMMA)
    tab_J_r, tab_J_c = float(tab.history["J_r"][-1]), tab.history["J_c"][-1]
    unconstrained = evaluate(
        cmdp, lexisafe_tabular(model, pib, kappa, n_iter=1, lambda_lr=0).policy
    )
    # the nearest tabular object to the interleaved deep schedule (see module docstring)
    Ac = np.stack([c.A for c in tab.critics_c])
    m = sum(np.exp(policy_weights("cost", A_c=Ac, j=j)[1]) for j in range(K))
    m = m + np.exp(policy_weights("reward", A_r=tab.critic_r.A, A_c=Ac, lam=tab.lam)[1])
    mix = pib * m / (pib * m).sum(1, keepdims=True)
    out = dict(
        dJ_r=abs(deep.J_r - tab_J_r) / scale,
        dJ_c=float(np.abs(deep.J_c - tab_J_c).max()) / scale,
        dlam=float(np.abs(tr.lam[0].numpy() - tab.lam).max() / np.abs(tab.lam).max()),
        tv=_tv(deep.policy, tab.policy),
        tv_mix=_tv(deep.policy, mix),
        control_dJ_c=float(np.abs(unconstrained.J_c - tab_J_c).max()) / scale,
        tab_J=(tab_J_r, tab_J_c.tolist()),
        deep_J=(deep.J_r, deep.J_c.tolist()),
        lam=(tab.lam.tolist(), tr.lam[0].tolist()),
    )
    print(f"\nS={S} K={K} {schedule}: " + ", ".join(f"{k}={v}" for k, v in out.items()))
    return out


def _check(out: dict) -> None:
    assert out["dJ_r"] < J_TOL and out["dJ_c"] < J_TOL
    assert out["dlam"] < LAM_RTOL
    assert out["tv"] < TV_TOL
    # negative control: ignoring the constraint (lam = 0) misses J_c by more than J_TOL
    assert out["control_dJ_c"] > J_TOL


@pytest.mark.parametrize("K", [1, 2], ids=["SC", "MC"])
def test_deep_lexisafe_matches_tabular_lexisafe(K):
    _check(run_pair(K=K, schedule="sequential", **FAST))


@pytest.mark.slow
@pytest.mark.parametrize("K", [1, 3], ids=["SC", "MC"])
def test_deep_lexisafe_matches_tabular_lexisafe_S30(K):
    _check(run_pair(K=K, schedule="sequential", **SLOW))


@pytest.mark.slow
@pytest.mark.parametrize("K", [1, 2], ids=["SC", "MC"])
def test_interleaved_schedule_measured_against_tabular(K):
    """A measurement, not an exact regression (no tabular counterpart; docstring)."""
    out = run_pair(K=K, schedule="interleaved", **FAST)
    assert out["dJ_r"] < INTERLEAVED_J_TOL and out["dJ_c"] < INTERLEAVED_J_TOL
