"""The checks behind the ledger: one module per part of the paper and the runner.

``common`` (the measurement record, example strategies, the search-based check),
``steps`` (the steps of the proofs of lemma_1 and theorem_1 to theorem_3 as gap functions),
``alg`` (the printed objectives and multiplier update of the algorithms), ``lexi``
(LexiSafe's behaviour, run exactly), ``definitions`` (definition_1 / definition_3 against
eq_2), ``rate_claims`` (adapters to ``proofs_check.rates``), and ``registry`` (which check
measures which claim; ``measure``, ``verdicts``).
"""
