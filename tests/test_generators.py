"""Families of CMDPs (lexi_tabular/generators.py): valid models with their stated properties."""

from __future__ import annotations

import importlib.util
import time
import warnings

import gymnasium as gym
import numpy as np
import pytest
import scipy.sparse as sp
from scipy.optimize import linprog

from lexi_tabular import concentrability, evaluate, value_iteration
from lexi_tabular.cmdp import TabularCMDP
from lexi_tabular.generators import (
    DEFAULT_GRID,
    cost_count_family,
    driving_cmdp,
    from_gymnasium,
    garnet,
    gym_return,
    hard_chain,
    hard_two_arm,
    hazard_gridworld,
    horizon_family,
    render_gridworld,
    state_count_family,
)

#: Monte Carlo agreement: |MC mean - exact| <= Z_CI standard errors (about 6e-5 two-sided
#: for a Gaussian mean; the seeds are fixed, so the tests are deterministic).
Z_CI = 4.0

FIELDS = ("P", "r", "c", "gamma", "d0", "kappa")


def _same(x, y) -> bool:
    if sp.issparse(x) or sp.issparse(y):
        if not (sp.issparse(x) and sp.issparse(y)) or x.shape != y.shape:
            return False
        return (x != y).nnz == 0
    x, y = np.asarray(x), np.asarray(y)
    return x.shape == y.shape and np.array_equal(x, y)


def differing_fields(m1: TabularCMDP, m2: TabularCMDP) -> set[str]:
    """Which of the model's defining arrays differ between two models."""
    return {f for f in FIELDS if not _same(getattr(m1, f), getattr(m2, f))}


# ---------------------------------------------------------------------------- every family


@pytest.mark.parametrize(
    ("name", "build"),
    [
        ("garnet", lambda: garnet(6, 2, 2, rng=1)),
        ("hazard_gridworld", lambda: hazard_gridworld(height=4, width=4, n_hazards=1, rng=1)),
        ("driving_cmdp", lambda: driving_cmdp(rng=1)),
        ("horizon_family", lambda: horizon_family([0.9], rng=1)[0]),
        ("cost_count_family", lambda: cost_count_family([1], rng=1)[0]),
        ("state_count_family", lambda: state_count_family([5], rng=1)[0]),
        ("hard_two_arm", lambda: hard_two_arm(rng=1)),
        ("hard_chain", lambda: hard_chain(rng=1)),
    ],
)
def test_every_generator_records_name_params_and_seed(name, build):
    m = build()
    assert isinstance(m, TabularCMDP)
    assert m.info["generator"] == name
    assert isinstance(m.info["params"], dict) and m.info["params"]
    assert m.info["seed"] == 1


# ---------------------------------------------------------------------------- garnet


def test_garnet_records_params_and_seed():
    m = garnet(12, 3, 2, K=2, gamma=0.9, rng=7)
    assert m.info["generator"] == "garnet"
    assert m.info["seed"] == 7
    assert m.info["params"]["S"] == 12
    assert garnet(12, 3, 2, rng=np.random.default_rng(7)).info["seed"] is None


def test_garnet_same_seed_same_model_and_different_seed_differs():
    a, b, c = (garnet(15, 3, 3, K=2, rng=s) for s in (1, 1, 2))
    assert differing_fields(a, b) == set()
    assert {"P", "r", "c"} <= differing_fields(a, c)  # negative control of the helper


def test_garnet_100k_states_builds(record_property):
    t0 = time.perf_counter()
    m = garnet(100_000, 10, 5, K=2, gamma=0.99, rng=0)
    elapsed = time.perf_counter() - t0
    record_property("garnet_S100000_A10_seconds", elapsed)
    print(f"garnet(S=100000, A=10, branching=5, K=2): {elapsed:.2f} s")
    assert m.is_sparse and m.P.nnz == 100_000 * 10 * 5
    assert np.all(np.diff(m.P.indptr) == 5)  # distinct next states per row


# ---------------------------------------------------------------------------- gridworld


def test_gridworld_is_valid_with_terminal_goal_and_nested_costs():
    m = hazard_gridworld(slip=0.2)
    kinds = [m.info["params"]["layout"][i][j] for i, j in m.info["cells"]]
    goal = np.array([k == "G" for k in kinds])
    assert m.K == 2 and m.cost_names == ("hazard", "proximity")
    np.testing.assert_array_equal(m.terminal, goal)
    g = int(np.flatnonzero(goal)[0])
    P = m.P_dense()
    assert np.all(P[g, :, g] == 1.0)  # absorbing
    assert np.all(m.r[g] == 0) and np.all(m.c[:, g] == 0)
    assert np.all(m.c[1] >= m.c[0] - 1e-15)  # proximity includes the hazard itself
    assert m.d0[0] == 1.0 and kinds[0] == "S"


def test_gridworld_hand_checked_step_next_to_goal():
    # Left of the goal at (2, 6) is (1, 6), above it; moving down reaches G w.p. 1 - slip.
    m = hazard_gridworld(slip=0.2)
    k = m.info["cells"].index((1, 6))
    assert m.r[k, 2] == pytest.approx(0.8)
    # From (1, 2) moving right enters the hazard (1, 3) w.p. 0.8.
    k = m.info["cells"].index((1, 2))
    assert m.c[0, k, 1] == pytest.approx(0.8)


def test_gridworld_without_slip_is_deterministic():
    P = hazard_gridworld(slip=0.0).P_dense()
    assert set(np.unique(P)) <= {0.0, 1.0}


def test_gridworld_hazard_terminal_option():
    m = hazard_gridworld(hazard_terminal=True)
    kinds = np.array([m.info["params"]["layout"][i][j] for i, j in m.info["cells"]])
    np.testing.assert_array_equal(m.terminal, np.isin(kinds, ["G", "H"]))


def test_gridworld_rendering():
    m = hazard_gridworld()
    assert render_gridworld(m) == "\n".join(DEFAULT_GRID)
    _, pi = value_iteration(m)
    pic = render_gridworld(m, pi, state=0).splitlines()
    assert pic[0][0] == "@" and pic[2][6] == "G" and pic[1][1] == "#"
    assert set("".join(pic)) <= set("#GH@^>v<")
    with pytest.raises(ValueError, match="hazard_gridworld"):
        render_gridworld(garnet(5, 2, 2, rng=0))


def test_gridworld_random_layout_is_connected_and_seeded():
    a = hazard_gridworld(height=6, width=7, n_hazards=4, rng=3)
    b = hazard_gridworld(height=6, width=7, n_hazards=4, rng=3)
    assert a.info["params"]["layout"] == b.info["params"]["layout"]
    assert a.info["seed"] == 3
    assert "".join(a.info["params"]["layout"]).count("H") == 4
    # The goal is reached with positive probability under the uniform policy.
    goal = int(np.flatnonzero(a.terminal)[0])
    assert evaluate(a, np.full((a.S, a.A), 0.25)).state_occupancy[goal] > 0


@pytest.mark.parametrize(
    ("layout", "msg"),
    [(["S.", "..."], "length"), (["S.x", "..G"], "unknown"), (["...", "..G"], "start")],
)
def test_gridworld_rejects_bad_layouts(layout, msg):
    with pytest.raises(ValueError, match=msg):
        hazard_gridworld(layout)


# ---------------------------------------------------------------------------- driving


def lexicographic_lp(m: TabularCMDP, order, kappa, tol: float = 1e-9):
    """An independent lexicographic solver (definition_3) by HiGHS on the occupancy LP.

    Stage j minimises J_c[order[j]] over the policies admitted so far, then admits those
    with J_c[order[j]] <= max(kappa[order[j]], its minimum) (held at the optimum when the
    threshold cannot be met); finally the reward is maximised.
    """
    S, A, g = m.S, m.A, m.gamma
    A_eq = np.kron(np.eye(S), np.ones((1, A))) - g * m.P_dense().reshape(S * A, S).T
    b_eq = (1 - g) * m.d0
    A_ub, b_ub = [], []
    for j in order:
        res = linprog(
            m.c[j].ravel(),
            A_ub=np.array(A_ub) if A_ub else None,
            b_ub=np.array(b_ub) if b_ub else None,
            A_eq=A_eq,
            b_eq=b_eq,
            method="highs",
        )
        assert res.status == 0
        A_ub.append(m.c[j].ravel() / (1 - g))
        b_ub.append(max(kappa[j], res.fun / (1 - g)) + tol)
    res = linprog(
        -m.r.ravel(), A_ub=np.array(A_ub), b_ub=np.array(b_ub), A_eq=A_eq, b_eq=b_eq, method="highs"
    )
    assert res.status == 0
    d = np.clip(res.x.reshape(S, A), 0, None)
    ds = d.sum(axis=1, keepdims=True)
    pi = np.where(ds > 1e-14, d / np.maximum(ds, 1e-300), 1.0 / A)
    return pi, evaluate(m, pi)


def test_driving_structure():
    m = driving_cmdp()
    assert m.cost_names == ("crash", "speed") and m.K == 2
    crashed = m.S - 1
    assert m.terminal[crashed] and m.terminal.sum() == 1
    P = m.P_dense()
    assert np.all(P[crashed, :, crashed] == 1.0)
    assert set(np.unique(m.c[1])) <= {0.0, 1.0}
    np.testing.assert_allclose(m.c[0], P[:, :, crashed] * (np.arange(m.S) != crashed)[:, None])
    # Gap 1 at speed 1, keep: the obstacle is hit for sure.
    assert m.c[0, m.state_names.index("g=1,v=1"), 1] == 1.0


def test_driving_order_changes_the_answer():
    """Crash -> Speed and Speed -> Crash give different policies (the MetaDrive ablation)."""
    m = driving_cmdp()
    kappa = (0.2, 1.0)
    pi_cs, v_cs = lexicographic_lp(m, [0, 1], kappa)
    pi_sc, v_sc = lexicographic_lp(m, [1, 0], kappa)
    assert v_cs.J_c[0] <= kappa[0] + 1e-6 < v_sc.J_c[0] - 0.1  # crash-first meets crash
    assert v_sc.J_c[1] <= kappa[1] + 1e-6 < v_cs.J_c[1] - 1.0  # speed-first meets speed
    assert np.abs(pi_cs - pi_sc).max() > 0.5


@pytest.mark.skipif(
    importlib.util.find_spec("lexi_tabular.solvers") is None,
    reason="lexi_tabular/solvers.py does not exist yet; the LP check above stands in",
)
def test_driving_order_changes_the_answer_with_project_solver():
    from lexi_tabular import solvers

    m = driving_cmdp(kappa=(0.2, 1.0))
    try:
        a = solvers.solve_lexicographic(m, order=[0, 1], on_infeasible="relax").solution
        b = solvers.solve_lexicographic(m, order=[1, 0], on_infeasible="relax").solution
    except (TypeError, AttributeError) as exc:  # another signature than assumed here
        pytest.skip(f"solve_lexicographic's interface differs: {exc}")
    assert a.J_c[0] < b.J_c[0] - 0.1
    assert b.J_c[1] < a.J_c[1] - 1.0
    # Both agree with the independent HiGHS LP above.
    for order, sol in (([0, 1], a), ([1, 0], b)):
        _, v = lexicographic_lp(m, order, (0.2, 1.0))
        np.testing.assert_allclose(sol.J_c, v.J_c, rtol=1e-5, atol=1e-6)
        assert sol.J_r == pytest.approx(v.J_r, rel=1e-5, abs=1e-6)


# ---------------------------------------------------------------------------- one-knob families


def test_horizon_family_differs_only_in_gamma():
    fam = horizon_family([0.5, 0.9, 0.99], rng=0)
    for m in fam[1:]:
        assert differing_fields(fam[0], m) == {"gamma"}
    assert [m.gamma for m in fam] == [0.5, 0.9, 0.99]
    assert [m.info["params"]["gamma"] for m in fam] == [0.5, 0.9, 0.99]
    assert fam[0].info["generator"] == "horizon_family"
    assert fam[0].info["base"]["generator"] == "garnet"


def test_horizon_family_keeps_a_given_base():
    base = hazard_gridworld()
    fam = horizon_family([0.8, 0.95], base=base)
    assert differing_fields(fam[0], base) == {"gamma"}
    np.testing.assert_array_equal(fam[0].terminal, base.terminal)


def test_cost_count_family_is_nested():
    fam = cost_count_family([0, 1, 3], rng=4, kappa=[1.0, 2.0, 3.0])
    big = fam[-1]
    assert [m.K for m in fam] == [0, 1, 3]
    for m in fam:
        assert differing_fields(m, big) <= {"c", "kappa"}
        np.testing.assert_array_equal(m.c, big.c[: m.K])
        np.testing.assert_array_equal(m.kappa, big.kappa[: m.K])
    assert fam[1].info["params"]["K"] == 1


def test_state_count_family_varies_only_S():
    fam = state_count_family([10, 20, 40], rng=5, K=2)
    again = state_count_family([10, 20, 40], rng=5, K=2)
    assert [m.S for m in fam] == [10, 20, 40]
    for m, m2 in zip(fam, again, strict=True):
        assert differing_fields(m, m2) == set()  # reproducible
        assert (m.A, m.K, m.gamma) == (4, 2, 0.9)
    inner = [dict(m.info["base"]["params"]) for m in fam]
    for p in inner:
        p.pop("S")
        p.pop("sparse")
    assert all(p == inner[0] for p in inner)


# ---------------------------------------------------------------------------- hard instances


@pytest.mark.parametrize("C_conc", [1.0, 3.0, 50.0])
def test_hard_two_arm_concentrability_is_the_knob(C_conc):
    m = hard_two_arm(gamma=0.9, C_conc=C_conc, A=3)
    C = concentrability(m, m.info["comparator_policy"], m.info["behaviour_policy"])
    assert C == pytest.approx(C_conc, rel=1e-9)


def test_hard_two_arm_values_match_the_construction():
    gamma = 0.95
    m = hard_two_arm(gamma=gamma, delta=0.001)
    p = m.info["params"]["p"]
    assert 1 - gamma * p == pytest.approx(4 * (1 - gamma) / 3)
    v = evaluate(m, m.info["comparator_policy"])
    assert v.V_r[1] == pytest.approx(1 / (1 - gamma * (p + 0.001)))
    assert v.V_r[2] == pytest.approx(1 / (1 - gamma * p))
    np.testing.assert_allclose(v.V_c[0], v.V_r)  # costs mirror the reward
    _, pi = value_iteration(m)
    assert pi[0, 0] == 1.0  # the near-tie arm 0 is optimal


@pytest.mark.parametrize("C_conc", [1.0, 2.0, 30.0])
def test_hard_chain_concentrability_is_the_knob(C_conc):
    m = hard_chain(gamma=0.9, C_conc=C_conc, rng=1)
    assert m.S == 10 + 2  # n = ceil(1 / (1 - gamma))
    C = concentrability(m, m.info["comparator_policy"], m.info["behaviour_policy"])
    assert C == pytest.approx(C_conc, rel=1e-8)


def test_hard_chain_comparator_is_optimal_and_lock_is_seeded():
    m = hard_chain(gamma=0.8, rng=2, A=3)
    _, pi = value_iteration(m)
    J_opt = evaluate(m, pi).J_r
    assert evaluate(m, m.info["comparator_policy"]).J_r == pytest.approx(J_opt)
    np.testing.assert_array_equal(m.info["lock"], hard_chain(gamma=0.8, rng=2, A=3).info["lock"])
    q = [hard_chain(gamma=0.8, C_conc=C, rng=2).info["params"]["q"] for C in (2, 10, 100)]
    assert q[0] > q[1] > q[2]  # more concentrability, less coverage of the lock action


def test_hard_instances_reject_bad_knobs():
    with pytest.raises(ValueError, match="C_conc"):
        hard_two_arm(C_conc=0.5)
    with pytest.raises(ValueError, match="C_conc"):
        hard_chain(C_conc=0.5, rng=0)
    with pytest.raises(ValueError, match="gamma"):
        hard_two_arm(gamma=0.2)


# ---------------------------------------------------------------------------- gymnasium import


def _mc_gym(env, action_of, gamma, n_episodes, seed, cost_of=None):
    """Discounted returns of a deterministic policy, rolled out in ``env`` itself."""
    env.reset(seed=seed)
    R = np.empty(n_episodes)
    C = np.empty(n_episodes)
    for ep in range(n_episodes):
        s, _ = env.reset()
        ret = cost = 0.0
        disc = 1.0
        while True:
            s2, rew, term, trunc, _ = env.step(int(action_of[s]))
            ret += disc * rew
            if cost_of is not None:
                cost += disc * cost_of(s, s2, rew)
            disc *= gamma
            s = s2
            if term or trunc:
                break
        R[ep], C[ep] = ret, cost
    return R, C


def test_frozenlake_exact_J_equals_monte_carlo_in_gymnasium():
    gamma = 0.95
    # T = 400 steps: gamma^T = 1.2e-9, below the Monte Carlo resolution.
    env = gym.make("FrozenLake-v1", max_episode_steps=400)
    m = from_gymnasium(env, gamma=gamma)
    assert m.S == 17 and m.terminal[16] and m.info["reward_map"] == {"shift": 0.0, "scale": 1.0}
    _, pi = value_iteration(m)
    v = evaluate(m, pi)
    holes = np.asarray(env.unwrapped.desc).reshape(-1) == b"H"
    n = 4000
    R, C = _mc_gym(
        env, pi.argmax(axis=1), gamma, n, seed=123, cost_of=lambda s, s2, rew: float(holes[s2])
    )
    for mc, exact in ((R, v.J_r), (C, v.J_c[0])):
        se = mc.std(ddof=1) / np.sqrt(n)
        assert abs(mc.mean() - exact) <= Z_CI * se, (mc.mean(), exact, se)
    # Negative control: the uniform policy's exact J is far outside this CI.
    J_unif = evaluate(m, np.full((m.S, m.A), 0.25)).J_r
    assert abs(R.mean() - J_unif) > Z_CI * R.std(ddof=1) / np.sqrt(n)


def test_cliffwalking_import_and_reward_map():
    gamma, T = 0.9, 200
    env = gym.make("CliffWalking-v1", is_slippery=True, max_episode_steps=T)
    m = from_gymnasium(env, gamma=gamma)
    # The map spans the rewards and the 0 paid after the end (the absorbing state pays the
    # mapped 0, 100/100 = 1): every policy's return moves by the same constant
    # (tests/test_gym_import.py). It was 1/99, fitted to the live rewards only.
    assert m.info["reward_map"] == pytest.approx({"shift": -100.0, "scale": 1 / 100})
    assert m.r.min() >= 0 and m.r.max() <= 1.0
    assert m.cost_names == ("cliff",)
    start = env.unwrapped.start_state_index
    assert m.d0[start] == 1.0
    # Stepping right from the start (3, 0): of the outcomes up, right, down (each 1/3) only
    # "right" is the cliff; the cost is that probability, as in gymnasium's own table.
    expected = sum(p for p, s2, rew, t in env.unwrapped.P[start][1] if rew == -100)
    assert expected == pytest.approx(1 / 3)
    assert m.c[0, start, 1] == pytest.approx(expected)
    # A hand policy: up from the bottom row, right along the rows above, down the last
    # column; with slip it sometimes falls (-100), so the return is random.
    act = np.array([0 if s // 12 == 3 else (2 if s % 12 == 11 else 1) for s in range(48)])
    pi = np.zeros((m.S, m.A))
    pi[np.arange(48), act] = 1.0
    pi[48, 0] = 1.0
    n = 1000
    R, _ = _mc_gym(env, act, gamma, n, seed=7)
    se = R.std(ddof=1) / np.sqrt(n)
    tail = 100 * gamma**T / (1 - gamma)  # the most the truncation at T can hide: 7e-7
    J_env = gym_return(m, pi)
    assert abs(R.mean() - J_env) <= Z_CI * se + tail, (R.mean(), J_env, se)
    # Control: the shifted model return (not mapped back) is far outside the interval.
    assert abs(R.mean() - evaluate(m, pi).J_r) > Z_CI * se + tail


def test_taxi_import_validates():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = gym.make("Taxi-v3") if "Taxi-v4" not in gym.envs.registry else gym.make("Taxi-v4")
    m = from_gymnasium(env, gamma=0.99)
    u = env.unwrapped
    assert (m.S, m.A, m.K) == (501, 6, 1)
    np.testing.assert_allclose(m.d0[:500], u.initial_state_distrib)
    assert m.info["reward_map"] == pytest.approx({"shift": -10.0, "scale": 1 / 30})
    # Cost = illegal pickup/dropoff: exactly the outcomes with reward -10.
    for s in (0, 17, 123, 499):
        for a in range(6):
            want = sum(p for p, s2, rew, t in u.P[s][a] if rew == -10)
            assert m.c[0, s, a] == pytest.approx(want)
    # The successful dropoffs (reward 20, terminated) lead to the absorbing state.
    P = m.P_dense()
    ends = [(s, p) for s in range(500) for p, _s2, _rew, term in u.P[s][5] if term]
    assert len(ends) == 4  # one successful dropoff per destination
    for s, p in ends:
        assert P[s, 5, 500] == pytest.approx(p)
        assert m.r[s, 5] == pytest.approx(1.0)  # +20 maps to the top of [0, 1]


def test_from_gymnasium_custom_costs_and_rejections():
    env = gym.make("FrozenLake-v1", is_slippery=False)
    m = from_gymnasium(
        env, cost_fn=lambda s, a, s2, rew, term: (float(term), 1.0), cost_names=("end", "step")
    )
    assert m.K == 2 and np.all(m.c[1, :16] == 1.0) and np.all(m.c[:, 16] == 0.0)
    with pytest.raises(ValueError, match="no transition table"):
        from_gymnasium(gym.make("CartPole-v1"))
