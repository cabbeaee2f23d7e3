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
    assert width_limit(4.0) == 0.3 and width_limit(-0.5) == 0.3
    # a CI that contains p decides only when narrow (half-width <= 0.15 here)
    assert decide((-0.55, -0.05), -0.5)[0] == "inconclusive"  # almost no decay: undecided
    assert decide((-0.62, -0.36), -0.5)[0] == "consistent"  # half-width 0.13
    assert decide((-0.66, -0.34), -0.5)[0] == "inconclusive"  # half-width 0.16


def _power(x, b, seeds=8, noise=0.05, floor=0.0, seed=0):
    rng = np.random.default_rng(seed)
    return (floor + x[None] ** b) * np.exp(noise * rng.standard_normal((seeds, x.size)))


def test_floor_rule_makes_a_non_decaying_error_inconsistent_with_its_size():
    x = np.geomspace(100, 1e5, 10)
    f = fit_exponent(x, _power(x, -0.5, floor=0.02), -0.5, name="t", knob="|D|",
                     bound=x ** -0.5)  # fmt: skip
    assert f.verdict == "inconsistent" and "floor" in f.reason
    assert f.extra["floor"]["in_bound_units"] > 1.0  # 0.0232 vs 1/sqrt(1e5) = 0.00316
    g = fit_exponent(x, _power(x, -0.5), -0.5, name="t", knob="|D|")
    assert g.verdict == "consistent" and not g.extra["floor"]["flagged"]


def test_lack_of_fit_makes_a_bent_curve_inconclusive():
    x = np.geomspace(100, 1e5, 10)
    bent = np.where(x < 3000, x**-0.1, 3000**-0.1 * (x / 3000) ** -1.2)
    Y = bent[None] * np.exp(0.05 * np.random.default_rng(1).standard_normal((8, x.size)))
    f = fit_exponent(x, Y, -0.5, name="t", knob="C")  # no floor rule off |D|
    assert f.verdict == "inconclusive" and "lack of fit" in f.reason


def test_a_ci_on_the_wrong_side_is_inconsistent_whatever_the_lack_of_fit():
    """Rule v3 step 2 decides before step 3: a bent curve whose CI lies wholly above the
    claimed exponent is inconsistent, its lack of fit still reported; the control is the
    same bend against a claim its CI contains, which the lack of fit leaves inconclusive."""
    x = np.geomspace(100, 1e5, 10)
    bent = np.where(x < 3000, x**0.0, (x / 3000) ** -0.45)
    Y = bent[None] * np.exp(0.02 * np.random.default_rng(2).standard_normal((8, x.size)))
    f = fit_exponent(x, Y, -0.5, name="t", knob="C")
    assert f.extra["lack_of_fit"]["flagged"] and f.ci[0] > -0.5, f.figure()
    assert f.verdict == "inconsistent" and "whatever the lack of fit" in f.reason, f.reason
    assert "lack of fit" not in f.figure().split("->")[1]  # the CI decided, not the bend
    g = fit_exponent(x, Y, f.slope, name="t", knob="C")  # claim inside the CI
    assert g.extra["lack_of_fit"]["flagged"] and g.verdict == "inconclusive", g.figure()


def test_a_floor_needs_three_points_in_its_last_decade():
    """Rule v3 step 1: the deep |D| grid (200, 1000, 5000, 20000) has 2 points in its last
    decade, too few for a floor; the CI decides (a non-decaying error is still above the
    claim). Control: the same floor on a grid with 4 points there is flagged as a floor."""
    x = np.array([200.0, 1000.0, 5000.0, 20000.0])
    f = fit_exponent(x, _power(x, -0.5, floor=0.5), -0.5, name="t", knob="|D|",
                     bound=x ** -0.5)  # fmt: skip
    fl = f.extra["floor"]
    assert fl["n_points"] == 2 and not fl["flagged"], fl
    assert f.verdict == "inconsistent" and "floor" not in f.reason, f.reason
    x4 = np.geomspace(200, 20000, 7)  # 4 points in [2000, 20000]
    g = fit_exponent(x4, _power(x4, -0.5, floor=0.5), -0.5, name="t", knob="|D|",
                     bound=x4 ** -0.5)  # fmt: skip
    assert g.extra["floor"]["n_points"] == 4 and g.extra["floor"]["flagged"]
    assert g.verdict == "inconsistent" and "floor" in g.reason, g.reason


def test_rule_is_declared_as_version_3_with_its_steps_in_order():
    from proofs_check.rates.fitting import RULE, RULE_STEPS, RULE_VERSION

    assert RULE_VERSION == 3 and RULE.startswith("rule v3 ")
    heads = ["too few points", "floor", "wrong side", "lack of fit", "the CI"]
    assert [s.split(" ")[0] for s in RULE_STEPS] == [h.split(" ")[0] for h in heads]
    assert all(f"{i}. {h}" in RULE for i, h in enumerate(heads))


def test_multiplicity_allowance_redecides_inconsistent_fits_at_the_bonferroni_level():
    from proofs_check.rates.fitting import with_multiplicity

    x = np.geomspace(100, 1e5, 6)
    rng = np.random.default_rng(3)
    Y = x[None] ** -0.4 * np.exp(0.25 * rng.standard_normal((8, x.size)))
    f = fit_exponent(x, Y, -0.5, name="t", knob="C")
    assert f.verdict == "inconsistent"
    (g,) = with_multiplicity([f])  # m = 1: unchanged
    assert g is f
    g = with_multiplicity([f] * 8)[0]
    lvl = g.extra["multiplicity"]["level"]
    assert lvl == pytest.approx(1 - 0.05 / 8)
    lo, hi = g.extra["multiplicity"]["ci"]
    assert lo <= f.ci[0] and hi >= f.ci[1]  # a wider CI
    assert g.verdict == ("inconsistent" if lo > -0.5 else "inconclusive")  # never consistent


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


def test_an_identically_zero_quantity_says_zero_at_every_point_not_an_exponent():
    x = np.geomspace(10, 1e4, 8)
    zero = fit_exponent(x, np.zeros((4, x.size)), -0.5, name="t", knob="x")
    assert zero.verdict == "consistent" and "zero at every point" in zero.reason
    assert "nan" not in zero.figure() and "no exponent" in zero.figure()
    # control: one positive point is named as such, not called zero everywhere
    Y = np.zeros((4, x.size))
    Y[:, 0] = 0.25
    one = fit_exponent(x, Y, -0.5, name="t", knob="x")
    assert one.verdict == "consistent" and "zero at every point" not in one.reason
    assert "positive at 1 of 8 points only (10: 0.25)" in one.reason, one.reason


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


# ----------------------------------------------------------------------------- quoted numbers
@pytest.mark.parametrize("cid", ["lemma1.statement"])
def test_numbers_quoted_in_rate_conditions_are_the_measured_ones(cid):
    """Every number a rate entry's condition quotes is recomputed from its measurement
    (``proofs_check.rates.conditions``); a changed measurement fails here."""
    from proofs_check.rates.conditions import rendered

    cond = claim(cid).condition
    missing = [frag for frag in rendered(cid, "ci") if frag not in cond]
    assert not missing, (missing, cond)


# ----------------------------------------------------------------------------- deep entries
DEEP_IDS = [
    "thm1.statement.deep",
    "thm2.statement.deep",
    "thm3.sample_complexity.deep",
    "cor1.k_scaling.deep",
]


@pytest.mark.parametrize("cid", DEEP_IDS)
def test_deep_entry_records_its_verdict_terms_and_prediction(cid):
    r = MEASURES[cid]("ci")
    assert r["verdict"] == claim(cid).expected, r["figure"]
    assert "against the exact optimum" in r["figure"] and "bias" in r["figure"]
    for K, table in r["decomposition"].items():
        for row in table:  # total = bias + estimation + approximation, term by term
            s = np.add(np.add(row["bias"], row["estimation"]), row["approximation"])
            assert np.allclose(s, row["total"], atol=1e-9), (K, row)
    assert set(r["regression"]) == {f"{g} K={k}" for g in ("paper", "corrected")
                                    for k in r["decomposition"]}  # fmt: skip
    check_convergence_protocol(r)
    p = r["prediction"]
    assert p["claimed"] and p["ranges"]["|D|"][1] / p["ranges"]["|D|"][0] >= 100  # 2 decades
    assert "rule v3" in p["rule"]
    assert Path(r["written"]["evidence"]).exists()
    if cid in ("thm1.statement.deep", "thm2.statement.deep"):
        check_knob_sweeps(r)


def check_convergence_protocol(r: dict) -> None:
    """A ``.deep`` entry's runs at convergence: every run records its updates, budget and the
    stopping rule's outcome; every point its per-seed deep-vs-tabular distance, its
    convergence and its gate; a fitted point is usable, and a point that is not is named
    in its fit's ``left_out``."""
    from proofs_check.rates.deep import STOP

    assert r["stop"] == STOP
    for run in r["runs"].values():
        assert run["steps"] <= run["budget"] and isinstance(run["converged"], bool)
    points = [row for t in r["decomposition"].values() for row in t]
    points += r["decomposition_C"] + r["decomposition_T"]
    for row in points:
        assert {"converged", "within_gate", "usable", "deep_vs_tab_over_scale_per_seed"} <= set(row)
        assert row["usable"] == (row["converged"] and row["within_gate"])
    for c in r["components"]:
        if c["role"] == "supplementary":
            continue
        assert len(c["extra"]["left_out"]) + c["extra"]["usable_points"] == c["extra"]["points"]
        if c["extra"]["usable_points"] < 3:
            assert c["verdict"] == "inconclusive"


def test_negative_control_the_protocol_check_catches_an_unlabelled_point():
    import copy
    import json

    from proofs_check.outputs import TRACKED_RESULTS

    ev = json.loads((TRACKED_RESULTS / "rates/ci/thm2_statement_deep.json").read_text())
    check_convergence_protocol(ev)
    bad = copy.deepcopy(ev)
    bad["decomposition_C"][0]["usable"] = not bad["decomposition_C"][0]["usable"]
    with pytest.raises(AssertionError):
        check_convergence_protocol(bad)
    bad = copy.deepcopy(ev)
    c = next(c for c in bad["components"] if c["role"] == "paper_total")
    c["extra"]["left_out"] = []
    with pytest.raises(AssertionError):
        check_convergence_protocol(bad)


def check_knob_sweeps(r: dict) -> None:
    """A theorem_1 / theorem_2 ``.deep`` entry's C (>= 1 decade) and T (>= 4x) sweeps: the
    same learners, fitted against both knobs in the paper regime, decomposed per point."""
    cs = r["C_sweep"]
    assert max(cs["C_target"]) / min(cs["C_target"]) >= 10
    assert np.allclose(cs["C"], cs["C_target"], rtol=1e-6)  # the exact C is the target's
    assert max(r["T_sweep"]["T"]) / min(r["T_sweep"]["T"]) >= 4
    assert np.allclose(r["T_sweep"]["C"], r["T_sweep"]["C_target"], rtol=1e-6)
    knobs = {c["knob"] for c in r["components"] if c["role"] == "paper_total"}
    assert knobs == {"|D|", "C", "T"}, knobs
    assert set(r["prediction"]["claimed"]) == {"|D|", "C", "T = 1/(1-gamma)"}
    for key in ("decomposition_C", "decomposition_T"):
        assert r[key]
        for row in r[key]:
            s = np.add(np.add(row["bias"], row["estimation"]), row["approximation"])
            assert np.allclose(s, row["total"], atol=1e-9), (key, row)


def _broken_knob_evidence():
    """The committed thm2.statement.deep evidence, and one break of each kind the check
    must catch."""
    import copy
    import json

    from proofs_check.outputs import TRACKED_RESULTS

    ev = json.loads((TRACKED_RESULTS / "rates/ci/thm2_statement_deep.json").read_text())

    def broken(edit):
        e = copy.deepcopy(ev)
        edit(e)
        return e

    return ev, {
        "C under a decade": broken(lambda e: e["C_sweep"].update(C_target=[2.0, 4.0, 8.0, 19.0])),
        "C off its target": broken(lambda e: e["C_sweep"]["C"].__setitem__(0, 2.1)),
        "T under 4x": broken(lambda e: e["T_sweep"].update(T=[2.5, 5.0, 9.0])),
        "no T fit": broken(lambda e: e.update(components=[
            c for c in e["components"] if c["knob"] != "T"])),
        "terms do not add up": broken(
            lambda e: e["decomposition_C"][0]["bias"].__setitem__(0, 9.0)),
        "no T decomposition": broken(lambda e: e.update(decomposition_T=[])),
    }  # fmt: skip


def test_negative_control_the_knob_sweep_check_catches_each_break():
    ev, breaks = _broken_knob_evidence()
    check_knob_sweeps(ev)  # the committed evidence passes
    for name, e in breaks.items():
        with pytest.raises(AssertionError):
            check_knob_sweeps(e)
            pytest.fail(f"{name}: not caught")


def test_block_buffer_gives_each_agent_its_own_dataset():
    import torch

    from proofs_check.rates.deep import BlockBuffer

    def rows(n, s):
        z = np.zeros(n)
        obs = np.full((n, 1), s, float)
        st = np.full(n, s, np.int64)
        return dict(observations=obs, actions=np.zeros(n, np.int64), rewards=z,
                    costs=z[:, None], next_observations=obs, terminals=z.astype(bool),
                    timeouts=z.astype(bool), states=st, next_states=st)  # fmt: skip

    buf = BlockBuffer([rows(5, 0), rows(50, 1), rows(7, 2)], n_states=3, n_actions=1)
    b = buf.sample(64, torch.Generator().manual_seed(0), 3)
    states = b.obs.argmax(-1)  # one-hot rows
    assert [set(states[g].tolist()) for g in range(3)] == [{0}, {1}, {2}]


def test_block_buffer_full_batch_is_each_agents_compressed_dataset():
    """Agent g's full batch holds block g's distinct rows with their frequencies, padded with
    weight-0 rows to the widest block; control: the blocks' pooled compression is another
    batch (it mixes the agents' datasets)."""

    from lexi_deep import ReplayBuffer
    from proofs_check.rates.deep import BlockBuffer

    def rows(states, actions):
        s = np.asarray(states, np.int64)
        z = np.zeros(len(s))
        return dict(observations=np.eye(3)[s], actions=np.asarray(actions, np.int64),
                    rewards=s.astype(float), costs=z[:, None], next_observations=np.eye(3)[s],
                    terminals=z.astype(bool), timeouts=z.astype(bool), states=s,
                    next_states=s)  # fmt: skip

    blocks = [rows([0, 0, 1, 0], [0, 0, 1, 0]), rows([2, 2], [1, 0])]
    buf = BlockBuffer(blocks, n_states=3, n_actions=2)
    b = buf.compressed(2)
    assert b.weight.shape == (2, 2)

    def law(batch, g):  # (state, action) -> weight of agent g
        out = {}
        for o, a, w in zip(batch.obs[g].argmax(-1), batch.act[g], batch.weight[g], strict=True):
            key = (int(o), int(a))
            out[key] = out.get(key, 0.0) + float(w)
        return out

    assert law(b, 0) == {(0, 0): 0.75, (1, 1): 0.25}
    assert law(b, 1) == {(2, 1): 0.5, (2, 0): 0.5}
    blocks3 = [rows([0, 1, 2], [0, 0, 0]), rows([1, 1], [1, 1])]
    b3 = BlockBuffer(blocks3, n_states=3, n_actions=2).compressed(2)
    assert sorted(b3.weight[1].tolist()) == [0.0, 0.0, 1.0]  # padded with weight 0
    assert law(b3, 1) == {(1, 1): 1.0}
    pooled = ReplayBuffer({k: np.concatenate([x[k] for x in blocks]) for k in blocks[0]})
    assert pooled.compressed(1).weight.shape[-1] == 4 != b.weight.shape[-1]
