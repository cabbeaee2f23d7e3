"""proofs_check: the claim ledger of the LexiSafe paper and its checks.

``python -m proofs_check verdicts --json`` prints every claim with its measured verdict;
``pytest proofs_check/`` asserts that each measured verdict equals the recorded one.

Layout: ``claims`` (the ledger: records only), ``checks`` (the checks; ``checks.registry``
maps each claim id to its check and runs them), ``search`` and ``exact`` (the adversarial
search and the exact backends they use), ``rates`` (the rate measurements), ``settings``
(the profiles, chosen by ``LEXISAFE_PROFILE``).

The names below are imported on first use, so that ``proofs_check.settings`` (which the
root ``conftest.py`` loads for every test folder) imports nothing but hypothesis.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "CLAIMS": ".claims",
    "Claim": ".claims",
    "VERDICTS": ".claims",
    "claim": ".claims",
    "Measurement": ".checks.common",
    "measure": ".checks.registry",
    "verdicts": ".checks.registry",
    "RATIONAL": ".exact",
    "RationalBackend": ".exact",
    "RationalCMDP": ".exact",
    "load_counterexample": ".exact",
    "SearchResult": ".search",
    "adversarial_search": ".search",
}

__all__ = list(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name], __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
