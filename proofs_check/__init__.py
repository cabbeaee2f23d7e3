"""proofs_check: the claim ledger of the LexiSafe paper and its checks.

``python -m proofs_check verdicts --json`` prints every claim with its measured verdict;
``pytest proofs_check/`` asserts that each measured verdict equals the recorded one.
"""

from .checks.common import Measurement
from .claims import CLAIMS, VERDICTS, Claim, claim, measure, verdicts
from .exact import RATIONAL, RationalBackend, RationalCMDP, load_counterexample
from .search import SearchResult, adversarial_search

__all__ = [
    "CLAIMS",
    "Claim",
    "Measurement",
    "VERDICTS",
    "claim",
    "measure",
    "verdicts",
    "RATIONAL",
    "RationalBackend",
    "RationalCMDP",
    "load_counterexample",
    "SearchResult",
    "adversarial_search",
]
