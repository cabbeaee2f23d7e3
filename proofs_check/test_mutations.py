"""The checks have power: a mutated implementation makes them fail; helpers are right."""

from __future__ import annotations

import dataclasses
from fractions import Fraction

import numpy as np
import pytest

import lexi_tabular.evaluation as ev
from lexi_tabular.algorithms import expectile as lt_expectile
from lexi_tabular.algorithms import tabular_iql
from lexi_tabular.generators import garnet
from proofs_check import outputs
from proofs_check.checks import alg
from proofs_check.checks.registry import CHECKS
from proofs_check.claims import claim
from proofs_check.exact import (
    FLOAT,
    RATIONAL,
    example_from_json,
    example_to_json,
    expectile,
    iql_fixed_point,
)
from proofs_check.search import adversarial_search


@pytest.fixture
def wrong_discount(monkeypatch, tmp_path):
    """evaluate_nu with gamma perturbed by 10% (a wrong discount in evaluation)."""
    real = ev.evaluate_nu
    # a mutated run's counterexamples go to a scratch results directory, never the tracked one
    monkeypatch.setenv(outputs.RESULTS_ENV, str(tmp_path))
    monkeypatch.delenv(outputs.WRITE_COUNTEREXAMPLES_ENV, raising=False)

    def mutated(cmdp, pi, nu=None):
        return real(dataclasses.replace(cmdp, gamma=0.9 * cmdp.gamma), pi, nu)

    monkeypatch.setattr(ev, "evaluate_nu", mutated)


@pytest.mark.parametrize("cid", ["control.pdl_any_pair", "thm1.pdl", "lemma1.eq19"])
def test_wrong_discount_makes_a_true_claim_fail(wrong_discount, cid):
    assert claim(cid).expected == "holds"
    assert CHECKS[cid]().verdict == "refuted"


def test_sign_flip_in_the_cost_loss_is_caught(monkeypatch):
    ok = adversarial_search(
        alg.loss_setting(key="L_c_eq8"), alg.gap_wrong_direction, max_examples=60
    )
    assert not ok.violated
    phase, _, direction, text = alg.PRINTED["L_c_eq8"]
    monkeypatch.setitem(alg.PRINTED, "L_c_eq8", (phase, +1.0, direction, text))
    bad = adversarial_search(
        alg.loss_setting(key="L_c_eq8"), alg.gap_wrong_direction, max_examples=60
    )
    assert bad.violated


def test_expectile_hand_values():
    q, p = np.array([0.0, 1.0]), np.array([0.5, 0.5])
    assert expectile(q, p, 0.5) == pytest.approx(0.5)
    # xi = 0.7: 0.3 * 0.5 * v = 0.7 * 0.5 * (1 - v)  =>  v = 0.7
    assert expectile(q, p, 0.7) == pytest.approx(0.7)
    qf = np.array([Fraction(0), Fraction(1)], dtype=object)
    pf = np.array([Fraction(1, 2), Fraction(1, 2)], dtype=object)
    assert expectile(qf, pf, Fraction(7, 10)) == Fraction(7, 10)


def test_expectile_matches_lexi_tabular():
    rng = np.random.default_rng(0)
    Q = rng.normal(size=(6, 4))
    pi_b = rng.dirichlet(np.ones(4), size=6)
    ours = np.array([expectile(Q[s], pi_b[s], 0.7) for s in range(6)])
    np.testing.assert_allclose(ours, lt_expectile(Q, pi_b, 0.7), atol=1e-12)


def test_iql_fixed_point_matches_tabular_iql():
    m = garnet(6, 3, 3, 1, 0.9, rng=1)
    pi_b = ev.uniform_policy(m)
    Q, V = iql_fixed_point(m, pi_b, m.c[0], 0.7)
    np.testing.assert_allclose(V, tabular_iql(m, pi_b, nu=0, xi=0.7).V, atol=1e-8)


def test_rational_backend_agrees_with_float():
    m = garnet(4, 2, 2, 1, 0.8, rng=3)
    pi = np.full((4, 2), 0.5)
    exf = example_from_json(example_to_json({"m": m, "pi": pi}))
    exr = example_from_json(example_to_json({"m": m, "pi": pi}), exact=True)
    Vf, Qf = FLOAT.values(exf["m"], exf["pi"], "c0")
    Vr, Qr = RATIONAL.values(exr["m"], exr["pi"], "c0")
    np.testing.assert_allclose(Vf, Vr.astype(float), rtol=1e-12)
    np.testing.assert_allclose(
        FLOAT.occupancy(exf["m"], exf["pi"]),
        RATIONAL.occupancy(exr["m"], exr["pi"]).astype(float),
        atol=1e-14,
    )
