"""``from_gymnasium`` keeps the environment's optimal policies (``generators/gym_import.py``).

The references are computed here, directly on gymnasium's own table ``env.unwrapped.P``
(value iteration and policy evaluation that treat ``terminated`` as the end of the
episode), never through the imported model; the imported model's optimum is then rolled
out in the environment itself (``env.reset`` / ``env.step``) and compared with them.

Monte Carlo agreement is ``|mean - reference| <= Z_CI * standard error`` with fixed seeds.
"""

from __future__ import annotations

import numpy as np
import pytest

from lexi_tabular import InvalidCMDPError, evaluate, solve_cmdp, solve_lexicographic
from lexi_tabular.generators import from_gymnasium, gym_return
from lexi_tabular.generators.gym_import import reward_affine_map

gym = pytest.importorskip("gymnasium")

Z_CI = 4.0
GAMMA = 0.99


def _taxi():
    return gym.make("Taxi-v4") if "Taxi-v4" in gym.envs.registry else gym.make("Taxi-v3")


# ----------------------------------------------------------------- references on env.P
def _env_matrices(u):
    """``R (S, A)`` expected reward and ``T (S, A, S)`` non-terminating transition mass of
    gymnasium's table (terminating outcomes leave the chain)."""
    nS, nA = u.observation_space.n, u.action_space.n
    R = np.zeros((nS, nA))
    T = np.zeros((nS, nA, nS))
    for s in range(nS):
        for a in range(nA):
            for p, s2, rew, term in u.P[s][a]:
                R[s, a] += p * rew
                if not term:
                    T[s, a, int(s2)] += p
    return R, T


def env_optimal_values(u, gamma, tol=1e-13, max_iter=100_000):
    """``V*`` of the environment's own return (``gamma = 1``: undiscounted) by value
    iteration on ``env.unwrapped.P``."""
    R, T = _env_matrices(u)
    V = np.zeros(R.shape[0])
    for _ in range(max_iter):
        Vn = (R + gamma * T @ V).max(axis=1)
        if np.abs(Vn - V).max() < tol:
            return Vn
        V = Vn
    raise AssertionError("value iteration did not converge")


def env_policy_values(u, pi, gamma, tol=1e-14, max_iter=200_000):
    """``V^pi`` of the environment's own return for a policy table ``pi (nS, A)``."""
    R, T = _env_matrices(u)
    r_pi = (pi * R).sum(axis=1)
    T_pi = np.einsum("sa,sat->st", pi, T)
    if gamma < 1:
        return np.linalg.solve(np.eye(len(r_pi)) - gamma * T_pi, r_pi)
    V = np.zeros(len(r_pi))  # gamma = 1: iterate (a singular system where pi never ends)
    for _ in range(max_iter):
        Vn = r_pi + gamma * T_pi @ V
        if np.abs(Vn - V).max() < tol:
            return Vn
        V = Vn
    raise AssertionError("policy evaluation did not converge")


def greedy_rollouts(env, action_of, n_episodes, seed, max_steps, gamma=GAMMA):
    """Roll a deterministic policy out in ``env``: per episode the undiscounted return,
    the discounted return, the start state, whether it terminated, and its length."""
    env.reset(seed=seed)
    out = {k: np.zeros(n_episodes) for k in ("R", "G", "s0", "term", "steps")}
    for ep in range(n_episodes):
        s, _ = env.reset()
        out["s0"][ep] = s
        R = G = 0.0
        disc = 1.0
        t = 0
        while t < max_steps:
            s, rew, term, trunc, _ = env.step(int(action_of[s]))
            t += 1
            R += rew
            G += disc * rew
            disc *= gamma
            if term or trunc:
                break
        out["R"][ep], out["G"][ep], out["term"][ep], out["steps"][ep] = R, G, term, t
    return out


def within_ci(x, ref):
    se = x.std(ddof=1) / np.sqrt(len(x))
    return abs(x.mean() - ref) <= Z_CI * se + 1e-12, (x.mean(), ref, se)


def old_auto_map_model(env, gamma):
    """The import as it was before this fix (negative control): the affine map fitted to the
    live rewards only, and an absorbing state paying 0 instead of the mapped 0."""
    rews = [
        rew for row in env.unwrapped.P.values() for outs in row.values() for *_, rew, _t in outs
    ]
    lo, hi = min(rews), max(rews)
    m = from_gymnasium(env, gamma=gamma, reward_map=(lo, 1.0 / (hi - lo)))
    r = m.r.copy()
    r[m.info["absorbing_state"]] = 0.0
    return m.replace(r=r)


def _act(pi):
    return pi.argmax(axis=1)


# ----------------------------------------------------------------- the rule itself
@pytest.mark.parametrize("make", ["CliffWalking", "Taxi"])
def test_the_affine_map_adds_the_same_constant_to_every_policy(make):
    """J_model(pi) = scale * J_env(pi) - scale * shift / (1 - gamma) for every policy."""
    env = gym.make("CliffWalking-v1") if make == "CliffWalking" else _taxi()
    u = env.unwrapped
    m = from_gymnasium(env, gamma=GAMMA)
    shift, scale = m.info["reward_map"]["shift"], m.info["reward_map"]["scale"]
    assert shift < 0 and m.r.min() >= 0 and m.r.max() <= 1.0
    assert np.all(m.r[m.info["absorbing_state"]] == pytest.approx(-scale * shift))
    old = old_auto_map_model(env, GAMMA)
    rng = np.random.default_rng(0)
    offsets, offsets_old = [], []
    for _ in range(3):
        pi = rng.dirichlet(np.ones(m.A), size=m.S)
        J_env = float(u.initial_state_distrib @ env_policy_values(u, pi[:-1], GAMMA))
        offsets.append(evaluate(m, pi).J_r - scale * J_env)
        assert gym_return(m, pi) == pytest.approx(J_env, rel=1e-9, abs=1e-9)
        assert gym_return(old, pi) == pytest.approx(J_env, rel=1e-9, abs=1e-9)
        offsets_old.append(evaluate(old, pi).J_r - old.info["reward_map"]["scale"] * J_env)
    np.testing.assert_allclose(offsets, -scale * shift / (1 - GAMMA), rtol=1e-9)
    # Negative control: with the absorbing state paying 0 the offset depends on the policy.
    assert np.ptp(offsets_old) > 1e-3


def test_reward_map_options_are_checked():
    env = gym.make("CliffWalking-v1")
    assert reward_affine_map([-100.0, -1.0]) == (-100.0, 0.01)  # 0 (after the end) counts
    assert reward_affine_map([0.0, 1.0]) == (0.0, 1.0)
    assert reward_affine_map([-10.0, -1.0, 20.0]) == pytest.approx((-10.0, 1 / 30))
    with pytest.raises(InvalidCMDPError, match="shift"):
        from_gymnasium(env, reward_map=(5.0, 1.0))  # the absorbing state would pay -5
    with pytest.raises(InvalidCMDPError, match="scale"):
        from_gymnasium(env, reward_map=(-100.0, 0.0))
    with pytest.raises(InvalidCMDPError, match=r"reward_map.*< 0"):
        from_gymnasium(env, reward_map=(-5.0, 1.0))  # -100 maps to -95: not clipped to 0
    with pytest.raises(InvalidCMDPError, match="reward_map"):
        from_gymnasium(env, reward_map="shift")
    with pytest.raises(InvalidCMDPError, match=r"reward_map = None.*-100\.0.*'auto'"):
        from_gymnasium(env, reward_map=None)


def test_an_import_without_thresholds_says_it_is_unconstrained():
    m = from_gymnasium(gym.make("CliffWalking-v1"), gamma=GAMMA)
    assert np.isinf(m.kappa).all() and "unconstrained" in repr(m)
    assert "unconstrained" not in repr(m.with_thresholds([0.0]))


# ----------------------------------------------------------------- CliffWalking
def test_cliffwalking_optimum_reaches_the_goal_with_return_minus_13():
    env = gym.make("CliffWalking-v1")  # deterministic; no time limit of its own
    u = env.unwrapped
    m = from_gymnasium(env, gamma=GAMMA).with_thresholds([0.0])  # the cliff is forbidden
    assert m.cost_names == ("cliff",)
    res = solve_lexicographic(m)
    pi = res.solution.policy
    assert res.solution.J_c[0] == pytest.approx(0.0, abs=1e-9)
    # The exact optimum is the environment's: 13 steps of -1, discounted.
    V_star = env_optimal_values(u, GAMMA)
    safe_13 = -(1 - GAMMA**13) / (1 - GAMMA)  # -12.2479
    assert V_star[u.start_state_index] == pytest.approx(safe_13, rel=1e-12)
    assert gym_return(m, pi) == pytest.approx(safe_13, rel=1e-9)
    out = greedy_rollouts(env, _act(pi), 1, seed=0, max_steps=300)
    assert out["term"][0] == 1 and out["steps"][0] == 13 and out["R"][0] == -13
    assert out["G"][0] == pytest.approx(safe_13, rel=1e-12)
    # Unconstrained, the optimum is the same path (a fall costs -100 and restarts).
    assert _act(solve_cmdp(m.with_thresholds([np.inf])).policy)[:48].tolist() == (
        _act(pi)[:48].tolist()
    )


def test_cliffwalking_old_auto_map_never_reaches_the_goal():
    """Negative control: the pre-fix map makes "never finish" optimal."""
    env = gym.make("CliffWalking-v1")
    old = old_auto_map_model(env, GAMMA).with_thresholds([0.0])
    res = solve_lexicographic(old)
    assert res.solution.J_r == pytest.approx(100.0, rel=1e-6)  # 1 a step forever
    assert gym_return(old, res.solution.policy) == pytest.approx(-100.0, rel=1e-6)
    out = greedy_rollouts(env, _act(res.solution.policy), 1, seed=0, max_steps=300)
    assert out["term"][0] == 0 and out["R"][0] == -300


# ----------------------------------------------------------------- FrozenLake
def test_frozenlake_deterministic_optimum_always_succeeds():
    env = gym.make("FrozenLake-v1", is_slippery=False)
    u = env.unwrapped
    m = from_gymnasium(env, gamma=GAMMA)
    assert m.info["reward_map"] == {"shift": 0.0, "scale": 1.0}  # rewards >= 0: identity
    sol = solve_cmdp(m)
    assert sol.J_r == pytest.approx(GAMMA**5, rel=1e-12)  # 6 steps, reward 1 on the last
    assert env_optimal_values(u, GAMMA)[0] == pytest.approx(GAMMA**5, rel=1e-12)
    assert env_optimal_values(u, 1.0)[0] == 1.0  # the known optimum: success always
    out = greedy_rollouts(env, _act(sol.policy), 50, seed=3, max_steps=100)
    assert (out["R"] == 1.0).all() and (out["steps"] == 6).all()


def test_frozenlake_slippery_optimum_attains_the_known_success_probability():
    """Slippery 4x4: the optimal success probability (no time limit) is 14/17 = 0.8235;
    the imported model's optimum attains it, exactly and in 10 000 Monte Carlo episodes."""
    env = gym.make("FrozenLake-v1", is_slippery=True, max_episode_steps=10_000)
    u = env.unwrapped
    m = from_gymnasium(env, gamma=GAMMA)
    sol = solve_cmdp(m)
    pi = sol.policy[:16]
    V_disc = env_optimal_values(u, GAMMA)
    assert sol.J_r == pytest.approx(V_disc[0], rel=1e-9)  # 0.5420
    V_succ = env_optimal_values(u, 1.0)
    assert V_succ[0] == pytest.approx(14 / 17, abs=1e-9)
    act = _act(pi)
    greedy = np.eye(4)[act]
    assert env_policy_values(u, greedy, 1.0)[0] == pytest.approx(14 / 17, abs=1e-9)
    n = 10_000
    out = greedy_rollouts(env, act, n, seed=11, max_steps=10_000)
    assert out["term"].all()  # no episode is cut by the time limit
    ok, why = within_ci(out["R"], 14 / 17)
    assert ok, why
    ok, why = within_ci(out["G"], sol.J_r)
    assert ok, why
    # Negative control: the CI tells the optimum from a near miss, the gamma = 0.9
    # optimum's 32/41 = 0.7805.
    near = _act(solve_cmdp(m.with_gamma(0.9)).policy[:16])
    p_near = env_policy_values(u, np.eye(4)[near], 1.0)[0]
    assert p_near == pytest.approx(32 / 41, abs=1e-9)
    assert not within_ci(out["R"], p_near)[0]


# ----------------------------------------------------------------- Taxi
def test_taxi_optimum_attains_the_optimal_return_in_every_episode():
    """Taxi: the optimal expected (undiscounted) return over the 300 start states is 7.93;
    the imported model's optimum attains V*(s0) exactly in every one of 2000 episodes."""
    env = _taxi()
    u = env.unwrapped
    m = from_gymnasium(env, gamma=GAMMA)
    sol = solve_cmdp(m)
    assert gym_return(m, sol.policy) == pytest.approx(
        float(u.initial_state_distrib @ env_optimal_values(u, GAMMA)), rel=1e-9
    )
    V1 = env_optimal_values(u, 1.0)
    J_opt = float(u.initial_state_distrib @ V1)
    assert J_opt == pytest.approx(7.93, abs=1e-9)
    n = 2000
    out = greedy_rollouts(env, _act(sol.policy), n, seed=5, max_steps=200)
    assert out["term"].all()
    np.testing.assert_array_equal(out["R"], V1[out["s0"].astype(int)])
    ok, why = within_ci(out["R"], J_opt)
    assert ok, why
    # Negative control: the pre-fix map never drops the passenger off.
    old = old_auto_map_model(env, GAMMA)
    bad = greedy_rollouts(env, _act(solve_cmdp(old).policy), 20, seed=5, max_steps=200)
    assert not bad["term"].any() and (bad["R"] <= -200).all()
