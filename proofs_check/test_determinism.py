"""The ledger is the same in every process: ``python -m proofs_check verdicts --json`` in a
fresh interpreter (another ``PYTHONHASHSEED``, no conftest) prints, byte for byte, the JSON
this pytest process computes."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from proofs_check import search, verdicts
from proofs_check.checks.common import REPO_ROOT
from proofs_check.settings import hypothesis_settings


def test_seeds_are_stable_and_distinct():
    assert search.stable_seed("lemma1.eq19") == search.stable_seed("lemma1.eq19")
    assert search.stable_seed("lemma1.eq19") != search.stable_seed("lemma1.eq20")


@pytest.mark.skipif(not hypothesis_settings().derandomize, reason="randomized profile")
def test_ledger_json_is_identical_in_a_fresh_process():
    here = json.dumps(verdicts(), indent=1)
    env = dict(os.environ, PYTHONHASHSEED="12345", OMP_NUM_THREADS="1")
    out = subprocess.run(
        [sys.executable, "-m", "proofs_check", "verdicts", "--json"],
        cwd=REPO_ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert out.returncode in (0, 1), out.stderr[-2000:]
    there = out.stdout.rstrip("\n")
    if there != here:
        a, b = json.loads(here), json.loads(there)
        diff = [x["id"] for x, y in zip(a, b, strict=False) if x != y]
        pytest.fail(f"ledger differs between processes in {diff}")
