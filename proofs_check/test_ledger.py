"""Every measured verdict equals the verdict recorded in the ledger."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from proofs_check import CLAIMS, VERDICTS, measure
from proofs_check.__main__ import main
from proofs_check.checks.common import REPO_ROOT
from proofs_check.claims import KINDS

REQUIRED = [
    "lemma1.contraction",
    "lemma1.eq19",
    "lemma1.eq20",
    "lemma1.uniform_convergence",
    "lemma1.statement",
    "thm1.pdl",
    "thm1.advantage_split",
    "thm1.jensen",
    "thm1.statement",
    "thm2.statement",
    "thm3.sample_complexity",
    "cor1.k_scaling",
    "def1.cmdp_as_lexicographic",
    "alg.loss_signs",
    "alg.fixed_point",
    "alg.phase_order",
    "alg.no_safety_drift",
    "alg.lambda_update",
]
RATES = [
    "lemma1.statement",
    "thm1.statement",
    "thm2.statement",
    "thm3.sample_complexity",
    "cor1.k_scaling",
]


def test_ledger_has_the_required_claims_once():
    ids = [c.id for c in CLAIMS]
    assert len(ids) == len(set(ids))
    for cid in REQUIRED:
        assert cid in ids


def test_ledger_entries_are_well_formed():
    for c in CLAIMS:
        assert c.expected in VERDICTS, c.id
        assert c.kind in KINDS, c.id
        assert c.label and c.location and c.statement and c.regime, c.id


@pytest.mark.parametrize("cid", [c.id for c in CLAIMS])
def test_measured_verdict_matches_ledger(cid):
    c = next(x for x in CLAIMS if x.id == cid)
    m = measure(cid)
    assert m.verdict in VERDICTS
    assert m.verdict == c.expected, f"{cid}: measured {m.verdict}, ledger {c.expected}: {m.figure}"
    if m.verdict == "refuted" and m.evidence.endswith(".json"):
        assert (REPO_ROOT / m.evidence).exists()
    if m.verdict == "inconclusive" and c.kind != "asymptotic rate":
        assert "plan" in m.evidence
    if c.kind == "asymptotic rate":  # the figure names the fits behind the verdict
        assert "exponent" in m.figure


def test_rate_claims_are_measured_with_evidence():
    from proofs_check.rates import EXPECTED

    for cid in RATES:
        for entry, which in ((cid, 0), (cid + ".paper_regime", 1)):
            c = next(x for x in CLAIMS if x.id == entry)
            assert c.expected == EXPECTED[cid][which], entry  # one record, two copies agree
            m = measure(entry)
            assert m.evidence.startswith("proofs_check/results/rates/")
            assert (REPO_ROOT / m.evidence).exists()
    for cid in ("control.rate_true_exponent", "control.rate_wrong_exponent"):
        assert next(x for x in CLAIMS if x.id == cid).expected == EXPECTED[cid][0]


def test_controls_show_both_directions():
    controls = [c for c in CLAIMS if c.id.startswith("control.")]
    assert {c.expected for c in controls} >= {"holds", "refuted"}
    for c in controls:
        assert measure(c.id).verdict == c.expected


def test_cli_prints_the_ledger_as_json(capsys):
    status = main(["verdicts", "--json"])
    rows = json.loads(capsys.readouterr().out)
    assert status == 0
    assert [r["id"] for r in rows] == [c.id for c in CLAIMS]
    for r in rows:
        assert {"id", "verdict", "expected", "figure", "evidence"} <= set(r)
        assert r["verdict"] == r["expected"]


def test_counterexample_files_belong_to_refuted_claims():
    refuted = {c.id for c in CLAIMS if c.expected == "refuted"}
    for p in (Path(__file__).parent / "counterexamples").glob("*.json"):
        assert p.stem in refuted, p
