"""The checks behind the ledger: one module per part of the paper (lemma_1, theorem_1-3,
the algorithms) and the negative controls."""
