"""Each stored counterexample is reloaded and re-checked in exact rational arithmetic."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

import proofs_check.checks.registry  # noqa: F401  (registers every gap)
from proofs_check.checks.common import GAPS
from proofs_check.checks.lexi import FLOAT_RECHECKS
from proofs_check.exact import FLOAT, RATIONAL, load_counterexample
from proofs_check.search import TOL

FILES = sorted((Path(__file__).parent / "counterexamples").glob("*.json"))


def test_there_are_counterexamples():
    assert len(FILES) >= 10


@pytest.mark.parametrize("path", FILES, ids=[p.stem for p in FILES])
def test_counterexample_rechecks_exactly(path):
    cid = path.stem
    ex, meta = load_counterexample(cid)
    if meta.get("recheck") == "float":
        # algorithm-behaviour claims (LPs, expectiles, trajectories): re-run in float64
        recheck = next(f for k, f in FLOAT_RECHECKS.items() if cid.startswith(k))
        lhs, rhs = recheck(ex, meta)
        assert lhs > rhs, f"{cid}: no longer violated ({lhs} <= {rhs})"
        if "gap" in meta:
            assert lhs == pytest.approx(max(meta["gap"], meta["viol"]), rel=1e-6, abs=1e-9)
        if "drift" in meta:
            assert lhs == pytest.approx(meta["drift"], rel=1e-6, abs=1e-9)
        return
    ex, meta = load_counterexample(cid, exact=True)
    lhs, rhs = GAPS[cid](ex, RATIONAL)
    assert isinstance(lhs, Fraction) or isinstance(rhs, Fraction), "not exact arithmetic"
    lhs, rhs = Fraction(lhs), Fraction(rhs)
    assert lhs > rhs, f"{cid}: exact lhs {float(lhs)} <= rhs {float(rhs)}"
    # the same relative margin the search used to call it a violation (search.TOL), exactly
    assert (lhs - rhs) / (1 + abs(lhs) + abs(rhs)) > Fraction(TOL)
    # and the float recheck reproduces the recorded numbers
    exf, _ = load_counterexample(cid)
    lf, rf = GAPS[cid](exf, FLOAT)
    np.testing.assert_allclose(
        [float(lf), float(rf)], [meta["lhs"], meta["rhs"]], rtol=1e-9, atol=1e-12
    )
    np.testing.assert_allclose(
        [float(lf), float(rf)], [float(lhs), float(rhs)], rtol=1e-9, atol=1e-12
    )
