"""Regression of the deep critics and policy extraction against the exact tabular answers.

Setting, fixed up front: a garnet CMDP with S = 5, A = 3, gamma = 0.8, one cost; N = 600
transitions with (s, a) uniform and s' ~ P; one-hot states; every (s, a) visited. The deep
critics train full-batch (the whole dataset each step, so the gradient is the exact gradient
of the empirical losses eq_3 to eq_6 and the minimiser is the empirical IQL fixed point).

Tolerances and budgets (stated before measuring; measured values in the report):
- critics: CRITIC_STEPS = 600 Adam steps at lr 3e-3, tau 0.1; sup error over visited pairs of
  Q (both twins, reward and cost) and of V, divided by the range of the exact Q, below
  CRITIC_TOL = 1e-2 (measured: about 1e-4 or less);
- policy: POLICY_STEPS = 400 Adam steps at lr 3e-2 on the reward-phase (lam = 0) and on the
  cost-phase loss with the critics frozen; total variation per visited state between the
  deep policy and the closed form pi(a|s) ∝ pi_b(a|s) exp(+-beta A(s, a)) of the exact
  advantages, below POLICY_TV_TOL = 2e-2.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lexi_deep import LexiSafeConfig, ReplayBuffer, build_trainer, policy_table
from lexi_tabular.cmdp import TabularCMDP
from lexi_tabular.generators import garnet

torch.set_num_threads(1)

S, A, N, GAMMA, XI = 5, 3, 600, 0.8, 0.7
CRITIC_STEPS, CRITIC_TOL = 600, 1e-2
POLICY_STEPS, POLICY_TV_TOL = 400, 2e-2


def _expectile(q: np.ndarray, w: np.ndarray, xi: float) -> np.ndarray:
    """Per-row xi-expectile of q (S, A) under weights w (S, A), by fixed-point iteration of
    v = sum w k q / sum w k with k = xi (q >= v), 1 - xi (q < v)."""
    v = (w * q).sum(1)
    for _ in range(200):
        k = np.where(q >= v[:, None], xi, 1 - xi) * w
        v = (k * q).sum(1) / k.sum(1)
    return v


def exact_iql(P, nu, pib, gamma, xi, iters=400):
    """The empirical IQL fixed point Q = nu + gamma P V, V = expectile_xi of Q under pi_b."""
    V = np.zeros(P.shape[0])
    for _ in range(iters):
        Q = nu + gamma * np.einsum("sat,t->sa", P, V)
        V = _expectile(Q, pib, xi)
    return Q, V


@pytest.fixture(scope="module")
def setup():
    cmdp = garnet(S, A, 2, K=1, gamma=GAMMA, rng=3)
    rng = np.random.default_rng(4)
    s, a = rng.integers(0, S, N), rng.integers(0, A, N)
    cdf = cmdp.P[s, a].cumsum(-1)
    s2 = np.minimum((rng.random(N)[:, None] > cdf).sum(-1), S - 1)
    ds = {
        "observations": np.eye(S)[s],
        "actions": a,
        "rewards": cmdp.r[s, a],
        "costs": cmdp.c[0, s, a],
        "next_observations": np.eye(S)[s2],
        "terminals": np.zeros(N, bool),
        "timeouts": np.zeros(N, bool),
        "states": s,
        "next_states": s2,
    }
    cnt = np.zeros((S, A, S))
    np.add.at(cnt, (s, a, s2), 1)
    assert (cnt.sum(-1) > 0).all()  # every pair visited
    P_hat = cnt / cnt.sum(-1, keepdims=True)
    pib = cnt.sum(-1) / cnt.sum((1, 2))[:, None]
    exact = [exact_iql(P_hat, cmdp.r, pib, GAMMA, XI), exact_iql(P_hat, cmdp.c[0], pib, GAMMA, XI)]
    try:  # cross-check against the tabular module where it exists
        from lexi_tabular.algorithms import tabular_iql

        model = TabularCMDP(P=P_hat, r=cmdp.r, c=cmdp.c, gamma=GAMMA, d0=np.full(S, 1 / S))
        for (Q, V), nu in zip(exact, (None, 0), strict=True):
            crit = tabular_iql(model, pib, nu=nu, xi=XI)
            np.testing.assert_allclose(crit.Q, Q, atol=1e-8)
            np.testing.assert_allclose(crit.V, V, atol=1e-8)
    except ImportError:
        pass
    cfg = LexiSafeConfig(
        batch_size=N,
        hidden=32,
        n_layers=2,
        gamma=GAMMA,
        critic_lr=3e-3,
        tau=0.1,
        kappa=(1.0,),
        xi_reward=XI,
        xi_cost=XI,
        actor_lr=3e-2,
        beta_r=1.0,
        beta_c=1.0,
        lambda_init=0.0,
        lambda_lr=0.0,
        seed=0,
    )
    buf = ReplayBuffer(ds)
    tr = build_trainer(cfg, obs_dim=S, action_dim=A, discrete=True, n_costs=1)
    batch = buf.all()
    for _ in range(CRITIC_STEPS):
        adv, _, _ = tr.critic_step(batch)
    sarsa_like = exact_iql(P_hat, cmdp.r, pib, GAMMA, 0.5)
    return tr, batch, adv, exact, pib, sarsa_like


def test_deep_critics_reach_the_exact_iql_fixed_point(setup):
    tr, _, _, exact, _, sarsa_like = setup
    with torch.no_grad():
        x = torch.eye(S)[None]
        Q = tr.critics.q(x[:, None, None])[0].numpy()  # (T, M, S, A)
        V = tr.critics.values(x)[0].numpy()  # (M, S)
    for m, (Qx, Vx) in enumerate(exact):
        scale = np.ptp(Qx)
        err_q = np.abs(Q[:, m] - Qx[None]).max() / scale
        err_v = np.abs(V[m] - Vx).max() / scale
        print(f"objective {m}: sup rel error Q {err_q:.2e}, V {err_v:.2e}")
        assert err_q < CRITIC_TOL and err_v < CRITIC_TOL
    # negative control: the fixed point at another expectile (xi = 0.5, SARSA on pi_b) is
    # further from the deep critic than the tolerance
    err = np.abs(Q[:, 0] - sarsa_like[0][None]).max() / np.ptp(exact[0][0])
    assert err > CRITIC_TOL


@pytest.mark.parametrize("phase", ["reward", "cost"])
def test_deep_policy_extraction_matches_the_closed_form(setup, phase):
    tr, batch, adv, exact, pib, _ = setup
    cfg = tr.config
    A_exact = [Q - V[:, None] for Q, V in exact]
    if phase == "reward":
        target = pib * np.exp(cfg.beta_r * A_exact[0])
        step = lambda: tr._reward_phase(batch, adv)  # noqa: E731  lam = 0: exp(beta_r A^r)
    else:
        target = pib * np.exp(-cfg.beta_c * A_exact[1])
        step = lambda: tr._cost_phase(0, batch, adv)  # noqa: E731
    target /= target.sum(1, keepdims=True)
    for _ in range(POLICY_STEPS):
        step()
    pi = policy_table(tr, S)
    tv = 0.5 * np.abs(pi - target).sum(1)
    print(f"{phase} phase: max TV to the closed form {tv.max():.2e}")
    assert tv.max() < POLICY_TV_TOL
    # negative control: the behaviour policy itself is further away than the tolerance
    assert (0.5 * np.abs(pib - target).sum(1)).max() > POLICY_TV_TOL
