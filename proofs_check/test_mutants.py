"""The exact-step checks have measured power: every mutant of every searched gap formula is
killed (its verdict differs from the claim's recorded one).

Default subset (fixed, to stay inside the default test budget): the first mutant listed for
each ``holds`` claim, through the check's own machinery at the check's own budget
(``proofs_check.mutants.run_mutant``). The measurement is the full run, ``python -m
proofs_check.mutants --json`` (every mutant, the whole machinery at the check's budget),
whose committed output (``results/ledger/mutants_ci.json``) is checked here to list every
mutant, all killed; every other mutant (those of the ``refuted`` claims included) runs live
under ``-m slow``. Power kills (a mutant of a ``holds`` claim refuted) and specificity kills
(a repaired formula of a ``refuted`` claim holding) are counted apart.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import pytest

from proofs_check import mutants
from proofs_check.checks.registry import SEARCHES
from proofs_check.claims import claim

COMMITTED = Path(__file__).parent / "results" / "ledger" / "mutants_ci.json"
FIRST = {}
for _m in mutants.MUTANTS:
    if claim(_m.claim).expected == "holds":
        FIRST.setdefault(_m.claim, _m)
REST = [m for m in mutants.MUTANTS if FIRST.get(m.claim) is not m]


def test_every_searched_claim_has_two_mutants():
    counts = Counter(m.claim for m in mutants.MUTANTS)
    assert set(counts) == set(SEARCHES)
    assert min(counts.values()) >= 2
    assert len({(m.claim, m.name) for m in mutants.MUTANTS}) == len(mutants.MUTANTS)


def _killed(mut):
    return mutants.run_mutant(mut, 1.0, full=True)


@pytest.mark.parametrize(
    "mut", list(FIRST.values()), ids=[f"{m.claim}:{m.name}" for m in FIRST.values()]
)
def test_mutant_is_killed(mut):
    r = _killed(mut)
    assert r["killed"], r


@pytest.mark.slow
@pytest.mark.parametrize("mut", REST, ids=[f"{m.claim}:{m.name}" for m in REST])
def test_other_mutant_is_killed(mut):
    r = _killed(mut)
    assert r["killed"], r


def test_committed_full_run_kills_every_mutant():
    data = json.loads(COMMITTED.read_text())
    rows = {(r["claim"], r["mutant"]): r for r in data["mutants"]}
    assert set(rows) == {(m.claim, m.name) for m in mutants.MUTANTS}
    assert all(r["killed"] for r in rows.values()), [k for k, r in rows.items() if not r["killed"]]


@pytest.mark.parametrize("cid", ["lemma1.eq19", "lemma1.eq20"])
def test_an_unchanged_formula_is_not_killed(cid):
    """Negative control: the claim's own gap, run as a mutant, keeps the recorded verdict."""
    _, gap, _ = SEARCHES[cid]
    r = mutants.run_mutant(mutants.Mutant(cid, "unchanged", "none", gap), 1 / 3, full=False)
    assert not r["killed"], r


def test_power_and_specificity_kills_are_counted_apart():
    """The committed run's kills split by the claim's recorded verdict; negative control: a
    killed mutant of a refuted claim adds a specificity kill, never a power kill, and a
    NaN-gap mutant is an error, not a kill."""
    data = json.loads(COMMITTED.read_text())
    s = mutants.kill_summary(data["mutants"])
    n_holds = sum(claim(m.claim).expected == "holds" for m in mutants.MUTANTS)
    assert s["power"]["mutants"] == n_holds
    assert s["specificity"]["mutants"] == len(mutants.MUTANTS) - n_holds
    assert s["power"]["killed"] + s["specificity"]["killed"] == sum(
        r["killed"] for r in data["mutants"]
    )
    one = [dict(claim="x", expected="refuted", verdict="holds", killed=True)]
    assert mutants.kill_summary(one)["power"]["killed"] == 0
    assert mutants.kill_summary(one)["specificity"]["killed"] == 1
    lines = mutants.summary_lines(s)
    assert lines[0].startswith("power kills: ") and lines[1].startswith("specificity kills: ")


def test_a_mutant_with_a_nan_gap_is_an_error_not_a_kill():
    import math

    cid = next(iter(FIRST))
    r = mutants.run_mutant(
        mutants.Mutant(cid, "nan", "a NaN gap", lambda ex, be: (math.nan, 1.0)), 1 / 3, False
    )
    assert r["verdict"] == "error" and not r["killed"] and cid in r["error"], r
    assert r["kind"] == "power"
