"""Tests of the rate machinery and the recorded verdicts of the rate claims.

The claim tests run each ``measure_<claim>`` under the ``ci`` profile and assert the
verdicts the ledger records (``expected`` of ``<claim>`` and ``<claim>.paper_regime`` in
``proofs_check.claims``): a change in the code, the data or the statistics shows up here.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from proofs_check.claims import claim
from proofs_check.rates import MEASURES, decide, fit_exponent, n_for_eps, width_limit


# ----------------------------------------------------------------------------- the rule
def test_decide_upper_bound_rule():
    assert decide((-0.6, -0.4), -0.5)[0] == "consistent"
    assert decide((-0.45, -0.3), -0.5)[0] == "inconsistent"  # decays slower than claimed
    assert decide((-1.2, -0.8), -0.5)[0] == "consistent"  # faster than claimed
    assert decide((-float("inf"), -0.6), -0.5)[0] == "consistent"
    assert decide((-1.2, 0.2), -0.5)[0] == "inconclusive"  # too wide
    assert decide((float("nan"), 0.0), -0.5)[0] == "inconclusive"
    assert width_limit(4.0) == 2.0 and width_limit(-0.5) == 0.5


def test_fit_exponent_recovers_a_power_law_and_rejects_a_wrong_one():
    x = np.geomspace(10, 1e4, 8)
    rng = np.random.default_rng(0)
    Y = x[None] ** -0.5 * np.exp(0.05 * rng.standard_normal((6, x.size)))
    f = fit_exponent(x, Y, -0.5, name="t", knob="x")
    assert abs(f.slope + 0.5) < 0.05 and f.verdict == "consistent"
    assert fit_exponent(x, Y, -1.0, name="t", knob="x").verdict == "inconsistent"


def test_fit_vanishing_quantity_is_consistent_with_a_decay():
    x = np.geomspace(10, 1e4, 8)
    Y = np.zeros((4, x.size))
    Y[:, 0] = 1.0
    assert fit_exponent(x, Y, -0.5, name="t", knob="x").verdict == "consistent"
    assert fit_exponent(x, Y, 0.5, name="t", knob="x").verdict == "inconclusive"


def test_n_for_eps_interpolates_and_censors():
    N = np.array([100.0, 1000.0, 10000.0])
    e = np.array([1.0, 0.1, 0.01])
    assert n_for_eps(N, e, 0.1) == pytest.approx(1000.0)
    assert n_for_eps(N, e, np.sqrt(0.1 * 0.01)) == pytest.approx(np.sqrt(1000 * 10000))
    assert n_for_eps(N, e, 0.001) == float("inf")
    assert n_for_eps(N, e, 2.0) == 100.0


# ----------------------------------------------------------------------------- controls
def test_control_true_exponent():
    r = MEASURES["control.rate_true_exponent"]("ci")
    assert r["verdict"] == claim("control.rate_true_exponent").expected
    assert all(c["verdict"] == "consistent" for c in r["components"])  # true by construction
    # this run's files (``written``; the tracked names are ``evidence``, ``plot``, ``csv``)
    assert all(Path(r["written"][k]).exists() for k in ("evidence", "plot", "csv"))


def test_control_wrong_exponent():
    r = MEASURES["control.rate_wrong_exponent"]("ci")
    assert r["verdict"] == claim("control.rate_wrong_exponent").expected
    assert all(c["verdict"] == "inconsistent" for c in r["components"])  # false by construction


# ----------------------------------------------------------------------------- the claims
CLAIM_IDS = [
    "lemma1.statement",
    "thm1.statement",
    "thm2.statement",
    "thm3.sample_complexity",
    "cor1.k_scaling",
]


@pytest.mark.parametrize("cid", CLAIM_IDS)
def test_rate_claim_verdict_matches_record(cid):
    r = MEASURES[cid]("ci")
    assert r["id"] == cid
    recorded = (claim(cid).expected, claim(f"{cid}.paper_regime").expected)
    assert (r["verdict"], r["paper_regime_verdict"]) == recorded, r["figure"]
    for key in ("figure", "evidence", "regime", "plot", "csv", "components"):
        assert r[key]
    # this run's files (``written``; the tracked names are ``evidence``, ``plot``, ``csv``)
    assert all(Path(r["written"][k]).exists() for k in ("evidence", "plot", "csv"))
    assert {c["role"] for c in r["components"]} >= {"headline", "paper_estimation"}
    if cid == "lemma1.statement":
        assert r["drawn_instances"]["n_examples"] > 0


# ----------------------------------------------------------------------------- near ties
def test_near_tie_gap_shrinks_like_root_D_and_stays_a_probability():
    from proofs_check.rates.sweeps import near_tie_gap

    g = [near_tie_gap(0.9, 1.0, n, 100) for n in (100, 400, 10_000)]
    assert g[0] == pytest.approx(0.1 / 2.7) and g[1] == pytest.approx(g[0] / 2)
    assert g[2] == pytest.approx(g[0] / 10)


def test_worst_over_c0_statistic_is_the_max_of_seed_means():
    from proofs_check.rates.measures import _worst_over_c0

    x = np.array([1.0, 2.0, 4.0])
    Y = np.zeros((2, 2, 3))
    Y[:, 0] = [1.0, 0.5, 0.0]
    Y[:, 1] = [0.2, 0.6, 0.3]
    xs, ys = _worst_over_c0(x)(Y)
    assert xs.tolist() == [1.0, 2.0, 4.0] and ys.tolist() == [1.0, 0.6, 0.3]


# ----------------------------------------------------------------------------- drawn instances
def test_counts_model_has_the_law_of_iid_counts():
    from lexi_tabular import evaluate, garnet
    from proofs_check.rates.drawn import counts_model

    m = garnet(4, 2, 2, 0, 0.8, rng=3)
    pi_b = np.full((4, 2), 0.5)
    emp = counts_model(m, pi_b, 200_000, 0)
    d = evaluate(m, pi_b).occupancy
    assert emp.counts.sum() == 200_000
    assert np.abs(emp.counts / 200_000 - d).max() < 5e-3
    P_hat = emp.P_hat(sparse=False)
    assert np.abs(P_hat - m.P_dense())[emp.counts > 1000].max() < 0.03


def test_lemma1_rate_on_hypothesis_drawn_instances():
    """No drawn instance violates the claimed |D|^-1/2 of E_{d^pi}|Q - Q_hat| (limit regime)
    beyond the stated allowance (``drawn`` module docstring); a violation is saved, shrunk."""
    from proofs_check.rates.drawn import BUDGET, CLAIM, save_counterexample, search_lemma1

    r = search_lemma1("ci")
    assert r.n_examples >= BUDGET["ci"]
    if r.violated:
        path = save_counterexample(CLAIM, r, biased=False)
        pytest.fail(f"violation on a drawn instance, saved to {path}: CI low {r.lhs}")


def test_lemma1_drawn_negative_control_is_found_shrunk_and_saved():
    """A biased estimator (10% of every row moved to uniform) must be caught; its minimal
    instance is saved, reloads, re-checks, and is no violation for the unbiased estimator."""
    from proofs_check.rates.drawn import (
        CONTROL,
        lemma1_rate_gap,
        recheck,
        save_counterexample,
        search_lemma1,
    )

    r = search_lemma1("ci", biased=True)
    assert r.violated
    path = save_counterexample(CONTROL, r, biased=True)
    still, fit = recheck(path)
    assert still and fit.slope > -0.4
    lo, thr = lemma1_rate_gap(r.counterexample)
    assert not lo > thr


def _saved_rate_counterexamples() -> list[Path]:
    from proofs_check.rates.drawn import COUNTEREXAMPLES_DIR

    return sorted(COUNTEREXAMPLES_DIR.glob("*.json"))


@pytest.mark.parametrize("path", _saved_rate_counterexamples(), ids=lambda p: p.stem)
def test_saved_rate_counterexample_still_violates(path):
    from proofs_check.rates.drawn import recheck

    still, fit = recheck(path)
    assert still, fit.figure()


# ----------------------------------------------------------------------------- bootstrap
def test_bootstrap_ci_is_scipys_percentile_interval():
    """``fitting.bootstrap_ci`` draws the resamples and takes the quantiles exactly as
    ``scipy.stats.bootstrap(method="percentile")`` with the same generator does."""
    from scipy import stats

    from proofs_check.rates.fitting import BOOT_SEED, N_RESAMPLES, bootstrap_ci

    y = np.random.default_rng(5).standard_normal(12)

    def stat(idx):
        return float(np.mean(y[np.asarray(idx, dtype=np.int64)]))

    ours, note = bootstrap_ci(y.size, stat)
    ref = stats.bootstrap(
        (np.arange(y.size),),
        stat,
        vectorized=False,
        n_resamples=N_RESAMPLES,
        method="percentile",
        random_state=np.random.default_rng(BOOT_SEED),
    ).confidence_interval
    assert ours == (ref.low, ref.high) and note is None


def test_degenerate_fits_are_decided_and_recorded_without_warnings():
    """Data whose resamples leave fewer than 2 positive points: a decay claim gets a CI
    reaching -inf (counted in ``extra["bootstrap"]``), any other claim an undefined CI with
    the reason recorded; neither prints a RuntimeWarning or DegenerateDataWarning, and the
    grid of such fits is drawn without a legend warning."""
    import warnings

    from proofs_check.rates.fitting import plot_fits

    x = np.geomspace(10, 1e4, 6)
    Y = np.zeros((8, x.size))
    Y[:, 0] = 1.0
    Y[:2, 1:3] = [0.5, 0.25]  # only 2 of 8 seeds are positive beyond the first point
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        decay = fit_exponent(x, Y, -0.5, name="t", knob="x")
        growth = fit_exponent(x, Y, 0.5, name="t", knob="x")
        empty = fit_exponent(x, np.zeros((4, x.size)), 0.5, name="t", knob="x")
        import tempfile

        with tempfile.TemporaryDirectory() as d:
            plot_fits(Path(d) / "g.png", [decay, growth, empty], "degenerate")
    assert decay.ci[0] == -np.inf and "slope -inf" in decay.extra["bootstrap"]
    assert decay.verdict == "consistent"
    assert np.isnan(growth.ci).all() and growth.verdict == "inconclusive"
    assert "undefined" in growth.reason and "undefined" in growth.extra["bootstrap"]
    # negative control: scipy's own bootstrap on the same statistic does warn
    from scipy import stats

    from proofs_check.rates.fitting import _positive_means, _slope

    st = _positive_means(x)

    def stat(idx):
        xb, yb = st(Y[idx.astype(np.int64)])
        return _slope(xb, yb) if xb.size >= 2 else np.nan

    with pytest.warns(stats.DegenerateDataWarning):
        stats.bootstrap(
            (np.arange(8),),
            stat,
            vectorized=False,
            n_resamples=99,
            method="percentile",
            random_state=np.random.default_rng(0),
        )
