"""The ledger gives the same JSON, byte for byte, whether its claims run in this process or
as tasks on a two-worker dask LocalCluster (``verdicts(scheduler=...)``; ``engine`` is
tested on its own in ``test_engine.py``)."""

from __future__ import annotations

import json
import os

import pytest

from proofs_check.checks.registry import verdicts
from proofs_check.engine import map_tasks
from proofs_check.settings import hypothesis_settings

#: Cheap claims of three kinds: a refuted search (stored counterexample), a holding search,
#: a rate control (bootstrap fits, evidence files), exact LPs.
CHEAP = ["lemma1.eq20", "thm1.pdl", "control.rate_true_exponent", "def1.cmdp_as_lexicographic"]


@pytest.mark.skipif(not hypothesis_settings().derandomize, reason="randomized profile")
def test_serial_and_local_cluster_ledgers_are_byte_identical(tmp_path, monkeypatch):
    monkeypatch.setenv("LEXISAFE_RESULTS", str(tmp_path / "results"))
    serial = json.dumps(verdicts(CHEAP, scheduler="serial"), indent=1)
    local = json.dumps(verdicts(CHEAP, scheduler="local", n_workers=2), indent=1)
    assert sorted(r["id"] for r in json.loads(serial)) == sorted(CHEAP)
    assert serial == local


def worker_pid(_item):
    """A task that depends on the process it runs in (the kind of bug the test looks for)."""
    return os.getpid()


def test_negative_control_process_state_shows_up_in_the_comparison():
    """A task reading process-global state gives other bytes on the cluster than in this
    process, so the comparison above can fail."""
    items = [0, 1, 2, 3]
    serial = map_tasks(worker_pid, items, scheduler="serial", progress=False)
    local = map_tasks(worker_pid, items, scheduler="local", n_workers=2, progress=False)
    assert json.dumps(serial) != json.dumps(local)
