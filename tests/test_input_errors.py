"""Inputs users bring: each gap gives a named error that says what to fix, and an infeasible
kappa warns once, in the units of what it thresholds. Every rejection has its control: the
corrected input is accepted."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from lexi_deep import LexiSafeConfig, ReplayBuffer, train
from lexi_tabular import (
    ROW_SUM_TOL,
    InfeasibleError,
    InvalidCMDPError,
    InvalidDatasetError,
    Support,
    TabularCMDP,
    evaluate,
    lexisafe_tabular,
    occupancy,
    sample_dataset,
    solve_cmdp,
    solve_lexicographic,
)
from lexi_tabular.data import dataset_state_model, uniform_behaviour
from lexi_tabular.errors import InfeasibleThresholdWarning
from lexi_tabular.generators import garnet

torch.set_num_threads(1)

CFG = LexiSafeConfig(batch_size=16, hidden=8, n_layers=1, gamma=0.9, kappa=(1.0,))


def continuous(n=64, obs=3, act=2, seed=0, scale=1.0):
    rng = np.random.default_rng(seed)
    o = rng.normal(size=(n, obs)).astype(np.float32)
    return {
        "observations": o,
        "actions": (scale * np.tanh(rng.normal(size=(n, act)))).astype(np.float32),
        "rewards": rng.random(n),
        "costs": rng.random(n),
        "next_observations": np.roll(o, 1, 0),
        "terminals": np.zeros(n, bool),
        "timeouts": np.zeros(n, bool),
    }


def caught(fn, category=InfeasibleThresholdWarning):
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        out = fn()
    return out, [w for w in rec if issubclass(w.category, category)]


# ------------------------------------------------------------------ lexi_deep inputs
def test_an_empty_dataset_is_named_before_anything_else():
    empty = {k: v[:0] for k, v in continuous().items()}
    with pytest.raises(InvalidDatasetError, match="actions: the dataset is empty"):
        train(CFG, empty, 1, progress=False)
    with pytest.raises(InvalidDatasetError, match="empty"):
        ReplayBuffer(empty)
    with pytest.raises(InvalidDatasetError, match="empty"):
        train(CFG, empty, 1, algorithm="bc_safe", kappa_episode=1.0, progress=False)
    with pytest.raises(InvalidDatasetError, match="dataset: None"):
        train(CFG, None, 1, progress=False)
    assert train(CFG, continuous(), 1, progress=False).steps == 1  # control


def test_next_observations_of_another_width_are_named():
    bad = dict(continuous(), next_observations=np.zeros((64, 4), np.float32))
    with pytest.raises(InvalidDatasetError, match=r"next_observations: width 4 differs.* 3"):
        ReplayBuffer(bad)
    assert ReplayBuffer(continuous()).obs_dim == 3  # control


def test_actions_outside_max_action_are_named_with_the_largest():
    data = continuous(scale=5.0)
    big = float(np.abs(data["actions"]).max())
    assert 4.0 < big <= 5.0
    with pytest.raises(
        InvalidDatasetError, match=rf"largest \|action\| = {big:.6g}.*max_action = 1"
    ):
        train(CFG, data, 1, progress=False)  # max_action defaults to 1
    with pytest.raises(InvalidDatasetError, match="max_action = 1"):
        train(CFG, None, 1, progress=False, buffer=ReplayBuffer(data))
    assert train(CFG, data, 1, max_action=5.0, progress=False).steps == 1  # control
    edge = dict(data, actions=np.clip(data["actions"], -1, 1))  # +-1 exactly is allowed
    assert train(CFG, edge, 1, progress=False).steps == 1
    # Compared in float32: float32(0.1) > 0.1, yet an action of 0.1 is within max_action 0.1.
    tenth = dict(data, actions=np.full((64, 2), 0.1))
    assert train(CFG, tenth, 1, max_action=0.1, progress=False).steps == 1


def test_a_missing_timeouts_is_an_error_as_in_dsrl():
    """DSRL's ``get_dataset`` refuses a file without ``timeouts``; so do we, with the fix."""
    data = continuous()
    del data["timeouts"]
    with pytest.raises(InvalidDatasetError, match=r"timeouts: missing.*np.zeros\(N, bool\)"):
        ReplayBuffer(data)
    with pytest.raises(InvalidDatasetError, match="timeouts: missing"):
        train(CFG, data, 1, progress=False)
    assert len(ReplayBuffer(dict(data, timeouts=np.zeros(64, bool)))) == 64  # control


def test_buffer_names_out_of_range_and_non_numeric_data():
    m = garnet(5, 3, 2, K=1, gamma=0.9, rng=0)
    D = sample_dataset(m, uniform_behaviour(m), 50, mode="iid", rng=0)
    tab = {k: np.array(v) for k, v in D.arrays().items()}
    with pytest.raises(InvalidDatasetError, match=r"states: row 0 = 9 out of range"):
        ReplayBuffer(dict(tab, states=np.where(np.arange(50) == 0, 9, tab["states"])), n_states=5)
    with pytest.raises(InvalidDatasetError, match=r"actions: row 2 = -1 out of range"):
        ReplayBuffer(dict(tab, actions=np.where(np.arange(50) == 2, -1, tab["actions"])))
    with pytest.raises(InvalidDatasetError, match="rewards: expected numbers"):
        ReplayBuffer(dict(continuous(), rewards=np.array(["x"] * 64)))
    with pytest.raises(InvalidDatasetError, match="next_observations: row 5 is NaN"):
        nxt = continuous()["next_observations"].copy()
        nxt[5, 0] = np.nan
        ReplayBuffer(dict(continuous(), next_observations=nxt))
    assert ReplayBuffer(tab).n_states == 5  # control


# ------------------------------------------------------------------ TabularCMDP inputs
def _model(**over):
    S, A = 4, 2
    kw = dict(
        P=np.full((S, A, S), 1 / S),
        r=np.full((S, A), 0.5),
        c=np.full((1, S, A), 0.25),
        gamma=0.9,
        d0=np.full(S, 1 / S),
    )
    kw.update(over)
    return kw


def test_a_float32_normalised_P_is_rejected_with_its_row_sum_and_the_fix():
    rng = np.random.default_rng(3)
    P32 = rng.random((4, 2, 4)).astype(np.float32)
    P32 /= P32.sum(axis=-1, keepdims=True)  # normalised in float32
    P = P32.astype(np.float64)
    err = np.abs(P.sum(axis=-1) - 1)
    assert ROW_SUM_TOL < err.max() < 1e-6
    with pytest.raises(InvalidCMDPError) as info:
        TabularCMDP(**_model(P=P))
    msg = str(info.value)
    s, a = np.argwhere(err > ROW_SUM_TOL)[0]
    for w in (f"P[s={s}, a={a}, :]", repr(float(P[s, a].sum())), "ROW_SUM_TOL", "float64"):
        assert w in msg, (w, msg)
    # Control: renormalised in float64 as the message says, it is accepted.
    P /= P.sum(axis=-1, keepdims=True)
    TabularCMDP(**_model(P=P))
    # A row that is simply wrong gets no float32 hint.
    Pw = _model()["P"].copy()
    Pw[1, 1, 0] += 0.2
    with pytest.raises(InvalidCMDPError, match="sums to 1.2") as info:
        TabularCMDP(**_model(P=Pw))
    assert "float32" not in str(info.value)


def test_a_wrongly_shaped_r_is_reported_as_r():
    with pytest.raises(InvalidCMDPError, match=r"^r: expected shape \(S, A\) = \(4, 2\)"):
        TabularCMDP(**_model(r=np.full((4, 3), 0.5)))
    with pytest.raises(InvalidCMDPError, match=r"^r: expected shape \(S, A\) = \(4, 2\)"):
        TabularCMDP(**_model(r=np.full((4, 3), 0.5), P=_sparse(_model()["P"])))
    # Control: a P of a malformed shape is still the one reported.
    with pytest.raises(InvalidCMDPError, match=r"^P: expected shape"):
        TabularCMDP(**_model(P=np.full((4, 2, 5), 0.2)))


def _sparse(P):
    import scipy.sparse as sp

    return sp.csr_matrix(P.reshape(-1, P.shape[-1]))


def test_infeasible_error_says_the_cost_once():
    m = TabularCMDP(**_model(kappa=[0.1]))  # every policy pays 0.25 / (1 - 0.9) = 2.5
    for call in (lambda: solve_lexicographic(m), lambda: solve_cmdp(m)):
        with pytest.raises(InfeasibleError) as info:
            call()
        assert str(info.value).count("cost 0") <= 1, str(info.value)
        assert info.value.least_value == pytest.approx(2.5)
    named = TabularCMDP(**_model(kappa=[0.1], cost_names=["crash"]))
    with pytest.raises(InfeasibleError) as info:
        solve_lexicographic(named)
    assert str(info.value).count("cost 0") == 1 and "crash" in str(info.value)
    # errors.py adds nothing to the raiser's message.
    assert str(InfeasibleError("stage 1 (cost 0): x", constraint="stage 1 (cost 0)")) == (
        "stage 1 (cost 0): x"
    )


# ------------------------------------------------------------------ infeasible kappa warns
@pytest.fixture(scope="module")
def g():
    m = garnet(8, 3, 3, K=2, gamma=0.9, rng=0)
    return m, uniform_behaviour(m)


@pytest.mark.parametrize("cost_estimate", ["dataset_value", "policy_exact"])
def test_lexisafe_tabular_warns_once_for_an_infeasible_kappa(g, cost_estimate):
    m, pi_b = g
    d_s = occupancy(m, pi_b).sum(axis=1)
    target = m.replace(d0=d_s / d_s.sum()) if cost_estimate == "dataset_value" else m
    least = solve_cmdp(target, maximize=0, constraints={}, restrict=Support(pi_b=pi_b)).J_c[0]
    assert least > 2.0
    _, ws = caught(
        lambda: lexisafe_tabular(m, pi_b, [0.1, 100.0], n_iter=5, cost_estimate=cost_estimate)
    )
    assert len(ws) == 1, [str(w.message) for w in ws]
    w = ws[0].message
    assert w.costs == (0,) and w.kappa == (0.1,) and w.least_values[0] == pytest.approx(least)
    assert "cost 0: kappa = 0.1 < least achievable" in str(w) and cost_estimate in str(w)
    # Control: a kappa the data's support can meet warns nothing.
    _, ws = caught(
        lambda: lexisafe_tabular(
            m, pi_b, [least + 0.01, 100.0], n_iter=5, cost_estimate=cost_estimate
        )
    )
    assert ws == []


def test_lexisafe_tabular_checks_later_costs_given_the_earlier_thresholds(g):
    m, pi_b = g
    alone = [
        solve_cmdp(m, maximize=j, constraints={}, restrict=Support(pi_b=pi_b)).J_c[j]
        for j in range(2)
    ]
    k0 = alone[0] + 1e-3  # cost 0 barely feasible: its stage pins the policy
    given = solve_cmdp(m, maximize=1, constraints={0: k0}, restrict=Support(pi_b=pi_b)).J_c[1]
    assert given > alone[1] + 1e-3
    k1 = 0.5 * (alone[1] + given)  # feasible alone, not after cost 0's threshold
    _, ws = caught(
        lambda: lexisafe_tabular(m, pi_b, [k0, k1], n_iter=2, cost_estimate="policy_exact")
    )
    assert len(ws) == 1 and ws[0].message.costs == (1,)
    assert ws[0].message.least_values[0] == pytest.approx(given)


def _tabular_data(seed=0, terminal_state=None):
    m = garnet(6, 3, 2, K=1, gamma=0.9, rng=seed)
    if terminal_state is not None:
        term = np.zeros(6, bool)
        term[terminal_state] = True
        m = m.replace(terminal=term)
    return m, sample_dataset(m, uniform_behaviour(m), 600, mode="trajectories", rng=seed)


def _least_dataset_value(D, gamma):
    """Independent reference: value iteration of the least cost value under the data's
    support (terminal rows end the episode), averaged over the data's states."""
    S, A = D.n_states, D.n_actions
    V = np.zeros(S)
    sa = D.states * A + D.actions
    n = np.bincount(sa, minlength=S * A).astype(float)
    c = np.bincount(sa, weights=D.costs, minlength=S * A)
    for _ in range(2000):
        cont = np.where(D.terminals, 0.0, V[D.next_states])
        q = (c + gamma * np.bincount(sa, weights=cont, minlength=S * A)) / np.maximum(n, 1)
        q = np.where(n > 0, q, np.inf).reshape(S, A)
        V_new = np.where(np.isfinite(q.min(1)), q.min(1), 0.0)
        if np.abs(V_new - V).max() < 1e-13:
            break
        V = V_new
    d = np.bincount(D.states, minlength=S) / len(D)
    return float(d @ V)


@pytest.mark.parametrize("terminal_state", [None, 2])
def test_train_warns_once_in_the_units_of_config_kappa(terminal_state):
    """LexiSafeConfig.kappa thresholds C_hat = E_{s~D}[V^c(s)]: the least achievable value is
    of that quantity (dataset-state average, gamma = config.gamma), not of J from d0."""
    _, D = _tabular_data(terminal_state=terminal_state)
    cfg = LexiSafeConfig(batch_size=16, hidden=8, n_layers=1, gamma=0.9, kappa=(0.05,))
    least = _least_dataset_value(D, cfg.gamma)
    model, pi_b = dataset_state_model(
        D.states, D.actions, D.next_states, D.costs, D.terminals, 6, 3, cfg.gamma
    )
    assert solve_cmdp(model, maximize=0, constraints={}, restrict=Support(pi_b=pi_b)).J_c[
        0
    ] == pytest.approx(least, rel=1e-8)
    assert least > 0.05
    _, ws = caught(lambda: train(cfg, D, 1, progress=False))
    assert len(ws) == 1 and ws[0].message.least_values[0] == pytest.approx(least, rel=1e-8)
    assert "E_{s~D}[V^c_j(s)]" in str(ws[0].message)
    # Controls: a kappa above the least value, another algorithm, the check off: no warning.
    ok = LexiSafeConfig(batch_size=16, hidden=8, n_layers=1, gamma=0.9, kappa=(least * 1.01,))
    assert caught(lambda: train(ok, D, 1, progress=False))[1] == []
    assert caught(lambda: train(cfg, D, 1, algorithm="iql", progress=False))[1] == []
    assert caught(lambda: train(cfg, D, 1, check_kappa=False, progress=False))[1] == []


def test_train_does_not_check_observation_datasets():
    """No exact least value exists for continuous observations: nothing is warned."""
    cfg = LexiSafeConfig(batch_size=16, hidden=8, n_layers=1, gamma=0.9, kappa=(0.0,))
    assert caught(lambda: train(cfg, continuous(), 1, progress=False))[1] == []


def test_the_dataset_state_model_is_the_empirical_one(g):
    """J_c of pi_b_hat on ``dataset_state_model`` is the plug-in E_{s~D}[V^c_{pi_b}(s)]."""
    m, D = _tabular_data()
    model, pi_b = dataset_state_model(
        D.states, D.actions, D.next_states, D.costs, D.terminals, 6, 3, 0.9
    )
    emp = D.empirical_model()
    plug = emp.to_cmdp(gamma=0.9, d0=emp.state_distribution, unseen="zero")
    V = evaluate(plug, emp.pi_b_hat).V_c[0]
    assert evaluate(model, pi_b).J_c[0] == pytest.approx(float(emp.state_distribution @ V))
