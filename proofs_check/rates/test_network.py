"""Tests of the network-size factor measurement (``network``).

The claim test runs ``measure_network_factor("ci")`` and asserts the verdict the ledger
records for ``thm1.network_factor`` and the factor comparison labels
(``NETWORK_COMPARISON_EXPECTED``); the controls show the same fit and rule flag a factor that is too
steep (a synthetic ``(d L log d)^1``, and the measured errors multiplied by ``x``).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from proofs_check.claims import claim
from proofs_check.rates.network import (
    NETWORK_CLAIMED,
    NETWORK_COMPARISON_EXPECTED,
    NETWORK_PROFILES,
    factor_comparison,
    measure_network_factor,
    network_factor,
    param_count,
    synthetic_factor_fit,
)


def _ci_x() -> np.ndarray:
    prof = NETWORK_PROFILES["ci"]
    S, A = prof["garnet"]["S"], prof["garnet"]["A"]
    sizes = [(w, prof["width_depth"]) for w in prof["widths"]]
    return np.array([network_factor(param_count(S, A, w, d), d + 1) for w, d in sizes])


# ----------------------------------------------------------------------------- the factor
@pytest.mark.parametrize("width,hidden", [(8, 2), (32, 1), (32, 3), (5, 4)])
def test_param_count_is_the_q_network_of_the_trainer(width, hidden):
    import torch

    from lexi_deep import Critics

    crit = Critics(
        8,
        3,
        True,
        1,
        hidden=width,
        n_layers=hidden,
        twin=False,
        n_agents=1,
        generator=torch.Generator().manual_seed(0),
    )
    n = sum(p.numel() for p in crit.q.parameters())  # one member: (1, 1, 1) stacks
    assert n == param_count(8, 3, width, hidden)
    assert len(crit.q.layers) == hidden + 1  # L = affine layers


def test_network_factor_by_hand():
    assert param_count(8, 3, 8, 2) == 8 * 8 + 8 + 8 * 8 + 8 + 8 * 3 + 3 == 171
    assert network_factor(171, 3) == pytest.approx(171 * 3 * math.log(171))


def test_factor_comparison_rule():
    assert factor_comparison((0.6, 0.9)) == "exceeds the factor"
    assert factor_comparison((0.3, 0.7)) == "tight"
    assert factor_comparison((0.1, 0.4)) == "loose"
    assert factor_comparison((-0.1, 0.2)) == "flat"
    assert factor_comparison((-0.3, -0.01)) == "opposite"
    assert factor_comparison((float("nan"), 0.0)) == "undetermined"


# ----------------------------------------------------------------------------- the trainer
def test_batched_training_is_deterministic_and_covers_every_pair():
    from lexi_tabular import garnet
    from proofs_check.rates.network import _datasets, _torch_threads, _train_size

    prof = dict(NETWORK_PROFILES["ci"], seeds=2, steps=25)
    g = prof["garnet"]
    model = garnet(g["S"], g["A"], g["branching"], K=0, gamma=g["gamma"], rng=g["seed"])
    data = _datasets(model, prof)
    for s, a in zip(data.s, data.a, strict=True):
        assert np.unique(s * model.A + a).size == model.S * model.A
    with _torch_threads(1):
        Q1 = _train_size(model, data, 8, 2, prof)
        Q2 = _train_size(model, data, 8, 2, prof)
    assert Q1.shape == (2, model.S, model.A)
    np.testing.assert_array_equal(Q1, Q2)
    assert not np.array_equal(Q1[0], Q1[1])  # the agents are separate critics


# ----------------------------------------------------------------------------- the claim
def test_network_factor_verdict_matches_record():
    r = measure_network_factor("ci")
    assert r["id"] == "thm1.network_factor"
    assert r["verdict"] == claim("thm1.network_factor").expected, r["figure"]
    for key in ("figure", "evidence", "regime", "plot", "csv", "components", "table"):
        assert r[key]
    # this run's files (``written``; the tracked names are ``evidence``, ``plot``, ``csv``)
    assert all(Path(r["written"][k]).exists() for k in ("evidence", "plot", "csv"))
    head = [c for c in r["components"] if c["role"] == "headline"]
    assert len(head) == 2
    # Labels of near-zero CIs ("opposite" / "flat"; the exact ones are the tracked evidence's
    # on its platform, test_results.py); what must hold anywhere is that the measured
    # exponent is neither as steep as the factor nor steeper.
    for knob, label in r["factor_comparison"].items():
        assert label in NETWORK_COMPARISON_EXPECTED[knob], r["factor_comparison"]
    for c in head:
        assert c["ci"][1] < NETWORK_CLAIMED, c["name"]
    # The deep critics were trained: at width 32 they sit on the empirical fixed point
    # (E_fit) far below the tabular estimation error they inherit (E_tab).
    row = next(t for t in r["table"] if (t["width"], t["hidden_layers"]) == (32, 2))
    assert row["E_fit_mean"] < 0.1 * r["E_tab"]["mean"]
    assert row["E_est_mean"] == pytest.approx(r["E_tab"]["mean"], rel=0.2)


# ----------------------------------------------------------------------------- controls
def test_control_a_factor_steeper_than_claimed_is_inconsistent():
    x = _ci_x()
    f = synthetic_factor_fit(x, 1.0)
    assert f.verdict == "inconsistent" and f.extra["factor_comparison"] == "exceeds the factor"
    g = synthetic_factor_fit(x, 0.5)
    assert g.verdict == "consistent" and g.extra["factor_comparison"] == "tight"
    h = synthetic_factor_fit(x, 0.0)
    assert h.verdict == "consistent" and h.extra["factor_comparison"] == "flat"


def test_control_measured_errors_times_x_are_inconsistent():
    """The measured width-sweep errors, each multiplied by its ``x`` (a true exponent near
    1), run through the same fit: the rule must reject the claimed +1/2."""
    from proofs_check.rates.fitting import fit_exponent

    r = measure_network_factor("ci")
    with open(r["written"]["csv"]) as fh:
        rows = [row for row in csv.DictReader(fh) if int(row["hidden_layers"]) == 2]
    widths = sorted({int(row["width"]) for row in rows})
    seeds = sorted({int(row["seed"]) for row in rows})
    Y = np.empty((len(seeds), len(widths)))
    x = np.empty(len(widths))
    for row in rows:
        j = widths.index(int(row["width"]))
        Y[seeds.index(int(row["seed"])), j] = float(row["E_est"])
        x[j] = float(row["x"])
    f = fit_exponent(x, Y * x[None], NETWORK_CLAIMED, name="measured * x", knob="x")
    assert f.verdict == "inconsistent", f.figure()
    assert fit_exponent(x, Y, NETWORK_CLAIMED, name="measured", knob="x").verdict == "consistent"
