"""The rate checks can fail: each kind of headline fit of ``proofs_check.rates`` run on a
real instance built to violate its claim and on one built to satisfy it, through the same
machinery (``fitting.fit_exponent`` with the floor rule, ``measures._fit_eps``,
``measures._fit_knob_sc``, ``measures._fit_T_near_tie``, ``fitting.with_multiplicity``), at
the seed count of the headline each kind stands for.

The instance and the learners are those of ``proofs_check.rates.power`` (its docstring): a
garnet's value estimate of the behaviour policy from iid rows (``|D|^-1/2`` in law), and
learners built to waste data (``|D|^-1/4``; ``|D|/K^2`` rows at ``K``; ``|D|/x^4`` rows at
``x``) or to carry a bias. The seed counts: ``N(eps)`` against ``1/eps`` and the chained
``T`` fit at the near-tie seeds (theorem_3's headline), against ``K`` at ``K_seeds``
(corollary_1's), the ``C`` and ``T`` exponents at fixed ``|D|`` at the near-tie seeds
(theorems 1 and 2), the ``|D|`` fit at the profile's ``seeds``. One replication (number 0) runs
here; how often each fit gives its intended verdict over 20 replications, by seed count, is
``proofs_check/results/rates/ci/power.json`` (``python -m proofs_check.rates.power``),
re-derived under ``-m slow``.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from proofs_check.rates import power
from proofs_check.rates.fitting import RESULTS_DIR, fit_exponent, with_multiplicity
from proofs_check.rates.sweeps import PROFILES

N = power.N
CI = PROFILES["ci"]
POWER_JSON = RESULTS_DIR / "ci" / "power.json"


def _bound() -> np.ndarray:
    m = power._instance()[0]
    return 1.0 / np.sqrt(N) / (1 - m.gamma)  # r_max / ((1 - gamma) sqrt|D|)


def test_d_fit_consistent_for_the_plug_in_and_inconsistent_for_a_biased_learner():
    sums = power._sums(0, int(CI["seeds"]))
    good = fit_exponent(N, power.errors(sums), -0.5, name="value estimate", knob="|D|",
                        bound=_bound())  # fmt: skip
    m, _, J = power._instance()
    biased = np.array([[abs(1.05 * c[n - 1] / n / (1 - m.gamma) - J) for n in N] for c in sums])
    bad = fit_exponent(N, biased, -0.5, name="biased value estimate", knob="|D|", bound=_bound())
    assert good.verdict == "consistent", good.figure()
    assert bad.verdict == "inconsistent" and bad.extra["floor"]["flagged"], bad.figure()
    assert bad.extra["floor"]["in_bound_units"] > 0  # the floor's size, in bound units
    # the multiplicity allowance of a 10-fit headline keeps this floor inconsistent
    (adj,) = with_multiplicity([bad] * 10)[:1]
    assert adj.verdict == "inconsistent", adj.reason


@pytest.mark.parametrize("knob, claimed", [("C", 0.5), ("T", 2.0)])
def test_knob_fit_at_fixed_d_consistent_at_the_claim_and_inconsistent_above(knob, claimed):
    """theorems 1 and 2's C and T headlines (a knob exponent at fixed ``|D|``, near-tie seeds):
    at knob value ``x`` the learner's error is ``x^(a - 1/2)`` times the estimate from
    ``n_knob / x`` rows, ``x^a n_knob^-1/2`` in law, with ``a`` the claimed exponent
    (consistent) and one more (inconsistent)."""
    sums = power._sums(0, int(CI["near_tie"]["seeds"]))
    x = np.asarray(CI[knob], dtype=float)
    n = int(CI["near_tie"]["n_knob"])

    def fit(a: float):
        cols = [xx ** (a - 0.5) * power.errors(sums, lambda _, xx=xx: n / xx)[:, 0] for xx in x]
        return fit_exponent(x, np.stack(cols, axis=1), claimed, name=f"x^{a:g}", knob=knob)

    good, bad = fit(claimed), fit(claimed + 1.0)
    assert good.verdict == "consistent", good.figure()
    assert bad.verdict == "inconsistent", bad.figure()


@pytest.fixture(scope="module")
def at_near_tie_seeds():
    return power.fits(0, int(CI["near_tie"]["seeds"]))


def test_n_eps_fit_consistent_at_root_rate_and_inconsistent_at_quarter_rate(at_near_tie_seeds):
    f = at_near_tie_seeds
    assert f["eps_root"].verdict == "consistent", f["eps_root"].figure()
    assert f["eps_quarter"].verdict == "inconsistent", f["eps_quarter"].figure()


def test_chained_t_fit_consistent_below_the_claim_and_inconsistent_above(at_near_tie_seeds):
    f = at_near_tie_seeds
    assert f["T_chain_below"].verdict == "consistent", f["T_chain_below"].figure()
    assert f["T_chain_above"].verdict == "inconsistent", f["T_chain_above"].figure()


def test_k_fit_consistent_for_linear_growth_and_inconsistent_for_quadratic():
    f = power.fits(0, int(CI["K_seeds"]))
    assert f["K_lin"].verdict == "consistent", f["K_lin"].figure()
    assert f["K_quad"].verdict == "inconsistent", f["K_quad"].figure()


def test_chained_n_for_eps_recovers_the_knob_exponent_and_ends_at_an_unreachable_point():
    from proofs_check.rates.measures import _pair_eps, chained_n_for_eps

    n = N.astype(float)
    x = np.array([1.0, 2.0, 4.0])
    curves = np.array([xx**1.5 * n**-0.5 for xx in x])  # N(eps) ~ x^3 eps^-2, no common eps
    eps = _pair_eps(curves)
    chained = chained_n_for_eps(n, curves, eps)
    assert np.polyfit(np.log(x), np.log(chained), 1)[0] == pytest.approx(3.0, abs=1e-6)
    # negative control: N at each pair's own eps, not chained, mixes eps levels and misses
    from proofs_check.rates.fitting import n_for_eps

    naive = [n_for_eps(n, curves[0], eps[0])]
    naive += [n_for_eps(n, curves[k + 1], e) for k, e in enumerate(eps)]
    assert abs(np.polyfit(np.log(x), np.log(naive), 1)[0] - 3.0) > 0.5
    flat = curves.copy()
    flat[2] = 10.0  # never reaches any eps: the chain ends there
    assert np.isnan(chained_n_for_eps(n, flat, _pair_eps(flat))[2])


def test_the_committed_power_table_sets_the_k_seeds_and_is_the_table_of_this_code():
    """corollary_1's K sweep runs at the smallest count of the table at which both K
    learners reach the target; the near-tie seeds' power is what the table reports (it is
    below the target for the quarter-rate learner: README)."""
    rec = json.loads(POWER_JSON.read_text())
    first = rec["smallest_by_learner"]
    assert first["K_lin"] is not None and first["K_quad"] is not None
    assert int(CI["K_seeds"]) == max(first["K_lin"], first["K_quad"])
    assert str(int(CI["near_tie"]["seeds"])) in rec["table"]
    assert rec["family"] == power.FAMILY and rec["intended"] == power.INTENDED


@pytest.mark.slow
def test_power_table_is_the_committed_one():
    rec = json.loads(POWER_JSON.read_text())
    got = power.power_table(rec["seeds"], int(rec["reps"]))
    for n in rec["seeds"]:
        assert got["table"][str(n)]["counts"] == rec["table"][str(n)]["counts"], n
