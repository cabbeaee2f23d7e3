"""TabularCMDPEnv (lexi_tabular/envs.py): a gymnasium environment whose returns are exact J."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
import scipy.sparse as sp
from gymnasium.utils.env_checker import check_env

from lexi_tabular import evaluate
from lexi_tabular.envs import ENV_IDS, TabularCMDPEnv, make_env, register_envs
from lexi_tabular.generators import driving_cmdp, garnet, hazard_gridworld

#: Monte Carlo agreement: |MC mean - exact J| <= Z_CI standard errors (fixed seeds).
Z_CI = 4.0


def _sparse_copy(m):
    return m.replace(P=sp.csr_matrix(m.P_flat))


MODELS = {
    "garnet_dense": lambda: garnet(10, 3, 2, K=2, rng=0),
    "garnet_sparse_K0": lambda: garnet(3000, 3, 2, K=0, rng=1),
    "gridworld": lambda: hazard_gridworld(),
    "driving": lambda: driving_cmdp(),
}


@pytest.mark.parametrize("name", sorted(MODELS))
def test_check_env_passes(name):
    env = TabularCMDPEnv(MODELS[name](), max_episode_steps=50, render_mode="ansi")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
    assert not [w for w in caught if "spec" not in str(w.message)], [str(w.message) for w in caught]


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_registered_ids_make_and_pass_check_env(env_id):
    env = gym.make(env_id, render_mode="ansi")
    check_env(env.unwrapped)
    assert env.spec.max_episode_steps == 200
    assert isinstance(env.unwrapped, TabularCMDPEnv)


def test_make_garnet_passes_kwargs_and_is_seeded():
    env = gym.make("lexisafe/Garnet-v0", S=7, A=2, K=3, rng=11)
    m = env.unwrapped.cmdp
    assert (m.S, m.A, m.K) == (7, 2, 3) and m.info["seed"] == 11
    assert env.observation_space == gym.spaces.Discrete(7)
    again = gym.make("lexisafe/Garnet-v0", S=7, A=2, K=3, rng=11).unwrapped.cmdp
    np.testing.assert_array_equal(m.P, again.P)
    short = gym.make("lexisafe/Garnet-v0", max_episode_steps=3)
    short.reset(seed=0)
    flags = [short.step(0)[3] for _ in range(3)]
    assert flags == [False, False, True]


def test_register_envs_is_idempotent():
    before = len(gym.envs.registry)
    assert register_envs() == list(ENV_IDS)
    register_envs()
    assert len(gym.envs.registry) == before
    with pytest.raises(ValueError, match="generator"):
        make_env("nope")


def test_step_reports_costs_and_reward_of_the_pair():
    m = garnet(6, 3, 2, K=2, rng=3)
    env = TabularCMDPEnv(m)
    s, _ = env.reset(seed=0)
    for t in range(20):
        a = t % 3
        s2, rew, term, trunc, info = env.step(a)
        assert rew == m.r[s, a]
        assert info["cost"] == m.c[0, s, a]  # cost 0: the most important
        np.testing.assert_array_equal(info["costs"], m.c[:, s, a])
        assert m.P[s, a, s2] > 0
        assert not term and not trunc
        s = s2
    env0 = TabularCMDPEnv(garnet(5, 2, 2, K=0, rng=0))
    env0.reset(seed=0)
    info = env0.step(0)[4]
    assert info["cost"] == 0.0 and info["costs"].shape == (0,)


def test_terminated_on_entering_a_terminal_state_and_truncated_by_limit():
    m = hazard_gridworld(slip=0.0)
    env = TabularCMDPEnv(m, max_episode_steps=100)
    cells = m.info["cells"]
    s, _ = env.reset(seed=0, options={"state": cells.index((1, 6))})
    s2, rew, term, trunc, _ = env.step(2)  # down into the goal
    assert cells[s2] == (2, 6) and term and not trunc and rew == 1.0
    env = TabularCMDPEnv(m, max_episode_steps=3)
    env.reset(seed=0)
    out = [env.step(3)[2:4] for _ in range(3)]  # left into the wall: stays at the start
    assert out == [(False, False), (False, False), (False, True)]


def test_same_seed_same_trajectory_sparse_and_dense_alike():
    m = garnet(30, 3, 4, K=1, rng=5)
    trajs = []
    for model in (m, _sparse_copy(m), m):
        env = TabularCMDPEnv(model)
        s, _ = env.reset(seed=42)
        traj = [s]
        for t in range(50):
            s = env.step(t % 3)[0]
            traj.append(s)
        trajs.append(traj)
    assert trajs[0] == trajs[2]
    assert trajs[0] == trajs[1]  # same CSR rows, same draws


def test_invalid_use_is_rejected():
    env = TabularCMDPEnv(garnet(5, 2, 2, rng=0))
    with pytest.raises(RuntimeError, match="reset"):
        env.step(0)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(2)
    with pytest.raises(ValueError, match="render_mode"):
        TabularCMDPEnv(garnet(5, 2, 2, rng=0), render_mode="human")
    with pytest.raises(TypeError):
        TabularCMDPEnv("not a model")


def test_ansi_render():
    env = TabularCMDPEnv(hazard_gridworld(), render_mode="ansi")
    env.reset(seed=0)
    frame = env.render()
    assert isinstance(frame, str) and frame.startswith("@") and "G" in frame
    env = TabularCMDPEnv(driving_cmdp(), render_mode="ansi")
    env.reset(seed=0)
    assert env.render() == "t=0 state=g=8,v=1\n"
    assert TabularCMDPEnv(garnet(5, 2, 2, rng=0)).render() is None


def _mc_returns(env, pi, gamma, T, n, seed):
    """Discounted reward and cost returns of ``pi`` over ``n`` episodes of ``T`` steps."""
    g = np.random.default_rng(seed)
    env.reset(seed=seed)
    K = env.cmdp.K
    R, C = np.zeros(n), np.zeros((n, K))
    cdf = np.cumsum(pi, axis=1)
    for ep in range(n):
        s, _ = env.reset()
        disc = 1.0
        for _ in range(T):
            a = min(
                int(np.searchsorted(cdf[s], g.random() * cdf[s, -1], side="right")), pi.shape[1] - 1
            )
            s, rew, term, trunc, info = env.step(a)
            R[ep] += disc * rew
            C[ep] += disc * info["costs"]
            disc *= gamma
            if term or trunc:
                break
    return R, C


@pytest.mark.parametrize("sparse", [False, True])
def test_monte_carlo_agrees_with_exact_J(sparse):
    """Rollouts in the env estimate evaluate(...).J_r and J_c within Z_CI standard errors.

    gamma = 0.8 and T = 80 steps: the discarded tail is at most gamma^T / (1 - gamma) = 8e-8,
    far below the standard error (~1e-2).
    """
    gamma, T, n = 0.8, 80, 2000
    m = garnet(8, 3, 3, K=2, gamma=gamma, rng=9)
    if sparse:
        m = _sparse_copy(m)
    pi = np.random.default_rng(1).dirichlet(np.ones(3), size=8)
    v = evaluate(m, pi)
    R, C = _mc_returns(TabularCMDPEnv(m), pi, gamma, T, n, seed=2)
    tail = gamma**T / (1 - gamma)
    se_r = R.std(ddof=1) / np.sqrt(n)
    assert abs(R.mean() - v.J_r) <= Z_CI * se_r + tail
    se_c = C.std(axis=0, ddof=1) / np.sqrt(n)
    assert np.all(np.abs(C.mean(axis=0) - v.J_c) <= Z_CI * se_c + tail)
    # Negative control: another policy's exact J lies outside the interval.
    other = evaluate(m, np.eye(3)[np.argmin(m.r, axis=1)]).J_r
    assert abs(R.mean() - other) > Z_CI * se_r + tail


def test_monte_carlo_agrees_on_a_model_with_terminal_states():
    gamma, T, n = 0.9, 150, 1500  # tail gamma^T / (1 - gamma) = 1.4e-6
    m = hazard_gridworld(slip=0.3, gamma=gamma, hazard_terminal=True)
    pi = np.full((m.S, m.A), 0.25)
    pi[:, 1] += 0.25  # drift right, towards the goal
    pi /= pi.sum(axis=1, keepdims=True)
    v = evaluate(m, pi)
    R, C = _mc_returns(TabularCMDPEnv(m), pi, gamma, T, n, seed=3)
    tail = gamma**T / (1 - gamma)
    for mc, exact in ((R, v.J_r), (C[:, 0], v.J_c[0]), (C[:, 1], v.J_c[1])):
        se = mc.std(ddof=1) / np.sqrt(n)
        assert abs(mc.mean() - exact) <= Z_CI * se + tail, (mc.mean(), exact, se)
