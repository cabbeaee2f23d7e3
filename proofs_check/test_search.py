"""The adversarial search decides every example it tries: a NaN or infinite gap is an error
naming the claim and the example, never a pass (``NaN > tol`` is false)."""

from __future__ import annotations

import math

import pytest
from hypothesis import strategies as st

from lexi_tabular.strategies import cmdps
from proofs_check.search import NonFiniteGapError, adversarial_search

EXAMPLES = st.fixed_dictionaries({"x": st.floats(0.0, 1.0)})


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_a_non_finite_gap_raises_naming_the_claim_and_the_example(bad):
    """Negative control: a gap that is NaN (or infinite) on part of the space must raise,
    where ``NaN > tol`` would count it as no violation."""

    def gap(ex, be):
        return (bad if ex["x"] > 0.5 else ex["x"]), 1.0

    with pytest.raises(NonFiniteGapError) as e:
        adversarial_search(EXAMPLES, gap, max_examples=50, key="lemma1.eq19")
    msg = str(e.value)
    assert msg.startswith("lemma1.eq19: the gap is not finite"), msg
    assert "'x': " in msg and e.value.example["x"] > 0.5  # the (shrunk) example, named


def test_a_nan_rhs_on_a_model_names_its_size():
    def gap(ex, be):
        return 0.0, math.nan

    with pytest.raises(NonFiniteGapError, match=r"thm1\.pdl: .* on the example S=\d+, A=\d+"):
        adversarial_search(
            st.fixed_dictionaries({"m": cmdps(max_S=3, max_A=2)}),
            gap,
            max_examples=10,
            key="thm1.pdl",
        )


def test_the_same_search_with_a_finite_gap_decides_without_error():
    """Control: the same strategy and budget with the NaN replaced by a number holds (and a
    violation is still found and shrunk)."""
    ok = adversarial_search(EXAMPLES, lambda ex, be: (ex["x"], 1.0), max_examples=50, key="c")
    assert not ok.violated and ok.n_examples == 50
    bad = adversarial_search(EXAMPLES, lambda ex, be: (ex["x"], 0.5), max_examples=50, key="c")
    assert bad.violated and bad.counterexample["x"] > 0.5
