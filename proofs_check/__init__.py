"""proofs_check: the claim ledger of the LexiSafe paper and its checks."""
