"""Where the checks write (``proofs_check.outputs``): a plain run writes under the results
directory the caller chose and leaves the tracked ``proofs_check/results/`` and
``proofs_check/counterexamples/`` untouched; ``LEXISAFE_WRITE_RESULTS=1`` /
``LEXISAFE_WRITE_COUNTEREXAMPLES=1`` write the tracked places, and only they."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from proofs_check import outputs
from proofs_check.checks.common import store_counterexample
from proofs_check.rates import measures

TRACKED_EVIDENCE = outputs.TRACKED_RESULTS / "rates" / "ci" / "control_rate_true_exponent.json"


def _stamp(p: Path) -> tuple[int, int]:
    st = p.stat()
    return st.st_ino, st.st_mtime_ns


@pytest.fixture
def run_dir(tmp_path, monkeypatch):
    """A fresh results directory for this test, no write switches set."""
    monkeypatch.setenv(outputs.RESULTS_ENV, str(tmp_path / "results"))
    monkeypatch.delenv(outputs.WRITE_RESULTS_ENV, raising=False)
    monkeypatch.delenv(outputs.WRITE_COUNTEREXAMPLES_ENV, raising=False)
    return tmp_path / "results"


def test_results_dir_follows_the_variables(run_dir, monkeypatch):
    assert outputs.results_dir() == run_dir.resolve()
    monkeypatch.setenv(outputs.WRITE_RESULTS_ENV, "1")
    assert outputs.results_dir() == outputs.TRACKED_RESULTS
    monkeypatch.delenv(outputs.WRITE_RESULTS_ENV)
    monkeypatch.delenv(outputs.RESULTS_ENV)
    default = outputs.results_dir()
    assert default == outputs.default_results_dir()
    assert outputs.REPO_ROOT not in default.parents  # a plain run never writes the tree


def test_a_plain_rate_measurement_leaves_the_tracked_evidence_alone(run_dir):
    """The uncached measurement writes its evidence, plot and table under the run's
    directory; the tracked evidence file is not even rewritten (same inode, same mtime);
    the rows still name the tracked file, whose content the run reproduces (to the last
    digits numpy's kernels may round differently on another CPU: ``test_results``'s
    tolerance)."""
    before = _stamp(TRACKED_EVIDENCE)
    res = measures.measure_control_true("ci")
    assert _stamp(TRACKED_EVIDENCE) == before
    for key in ("evidence", "plot", "csv"):
        written = Path(res["written"][key])
        assert written.exists() and run_dir.resolve() in written.parents, key
    assert res["evidence"] == outputs.rel_path(TRACKED_EVIDENCE)
    from proofs_check.test_results import differences

    fresh = json.loads(Path(res["written"]["evidence"]).read_text())
    assert not differences(json.loads(TRACKED_EVIDENCE.read_text()), fresh)


def test_a_rate_result_cached_in_another_results_dir_names_the_tracked_evidence(
    run_dir, tmp_path, monkeypatch
):
    """A rate result cached in the process (``measures.measured``) keeps the paths of the
    directory it was written in; its ledger row, built after the results directory changed,
    still names the tracked evidence (the order of a test session cannot change a row)."""
    from proofs_check.checks.rate_claims import rate_check

    measures._measured.cache_clear()
    first = rate_check("control.rate_true_exponent")()
    monkeypatch.setenv(outputs.RESULTS_ENV, str(tmp_path / "elsewhere"))
    second = rate_check("control.rate_true_exponent")()
    tracked = outputs.rel_path(TRACKED_EVIDENCE)
    assert first.evidence == second.evidence == tracked
    # control: naming by the written path alone depends on the directory of the moment
    written = second.details["written"]["evidence"]
    assert run_dir.resolve() in Path(written).parents
    assert outputs.evidence_name(written) != tracked


def test_a_row_names_the_file_this_run_wrote_with_the_committed_one_beside(
    run_dir, tmp_path, monkeypatch
):
    """The verdict row names the evidence file in this run's results directory, with the
    committed file beside it; a result cached from another directory is copied into the
    current one first, so the row depends on the results directory, not on the session's
    order; with ``LEXISAFE_WRITE_RESULTS=1`` the row names the tracked file alone."""
    from proofs_check.checks import registry

    measures._measured.cache_clear()
    cid = "control.rate_true_exponent"
    monkeypatch.setattr(registry, "measure", lambda c: registry.CHECKS[c]())
    tracked = outputs.rel_path(TRACKED_EVIDENCE)
    ((row, m),) = registry.measurements([cid])
    here = run_dir.resolve() / "rates" / "ci" / TRACKED_EVIDENCE.name
    assert row["evidence"] == f"{here} (committed: {tracked})"
    assert outputs.evidence_paths(row["evidence"]) == (str(here), tracked)
    assert m.evidence == tracked  # the measurement's own name stays the recorded one
    elsewhere = tmp_path / "elsewhere"
    monkeypatch.setenv(outputs.RESULTS_ENV, str(elsewhere))
    ((row2, _),) = registry.measurements([cid])  # cached in measures, written in run_dir
    moved = elsewhere.resolve() / "rates" / "ci" / TRACKED_EVIDENCE.name
    assert row2["evidence"] == f"{moved} (committed: {tracked})"
    assert moved.read_bytes() == here.read_bytes()
    monkeypatch.setenv(outputs.WRITE_RESULTS_ENV, "1")
    assert outputs.evidence_row(here, tracked) == tracked


def test_negative_control_write_results_does_write_the_tracked_place(run_dir, monkeypatch):
    """With ``LEXISAFE_WRITE_RESULTS=1`` the same call writes the tracked directory (here a
    stand-in for it), so the test above would notice a writer that ignores the switch."""
    fake = run_dir.parent / "tracked"
    monkeypatch.setattr(outputs, "TRACKED_RESULTS", fake)
    monkeypatch.setenv(outputs.WRITE_RESULTS_ENV, "1")
    res = measures.measure_control_true("ci")
    assert fake.resolve() in Path(res["written"]["evidence"]).resolve().parents
    assert not (run_dir / "rates").exists()


def test_counterexamples_are_tracked_only_with_their_switch(run_dir, monkeypatch):
    ex = {"x": np.array([1.0, 2.0])}
    name = store_counterexample("test.not_a_claim", ex, {"lhs": 1.0, "rhs": 0.0})
    written = run_dir / "counterexamples" / "test.not_a_claim.json"
    assert written.exists() and not (outputs.TRACKED_COUNTEREXAMPLES / written.name).exists()
    assert name == outputs.rel_path(written)  # no tracked twin: named where written
    assert json.loads(written.read_text())["lhs"] == 1.0
    # a claim with a stored counterexample is named by the stored (tracked) file
    assert outputs.evidence_name(run_dir / "counterexamples" / "lemma1.eq20.json") == (
        "proofs_check/counterexamples/lemma1.eq20.json"
    )
    # negative control: with the switch, the tracked directory (a stand-in) is written
    fake = run_dir.parent / "tracked_cx"
    monkeypatch.setattr(outputs, "TRACKED_COUNTEREXAMPLES", fake)
    monkeypatch.setenv(outputs.WRITE_COUNTEREXAMPLES_ENV, "1")
    store_counterexample("test.not_a_claim", ex, {"lhs": 1.0, "rhs": 0.0})
    assert (fake / "test.not_a_claim.json").exists()


def test_rate_counterexamples_follow_the_same_switch(run_dir):
    from proofs_check.rates.drawn import COUNTEREXAMPLES_DIR

    p = outputs.counterexample_path("x", COUNTEREXAMPLES_DIR)
    assert p == run_dir.resolve() / "rates" / "counterexamples" / "x.json"
    assert outputs.tracked_twin(p) == COUNTEREXAMPLES_DIR / "x.json"


def test_atomic_write_leaves_no_temporary_file(tmp_path):
    p = outputs.atomic_write_text(tmp_path / "a" / "f.txt", "one")
    outputs.atomic_write_text(p, "two")
    assert p.read_text() == "two"
    assert sorted(x.name for x in p.parent.iterdir()) == ["f.txt"]
