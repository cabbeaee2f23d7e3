"""Adversarial search for a violation of an inequality, with hypothesis doing the shrinking.

A check supplies a strategy of examples and a function ``gap(example, backend) -> (lhs, rhs)``
for a claim ``lhs <= rhs``. :func:`adversarial_search` runs ``hypothesis.find`` for an
example with ``lhs > rhs + tol * (1 + |lhs| + |rhs|)`` under the loaded hypothesis profile
(``ci``: derandomized, so the same examples and the same verdict every run), recording the
worst relative gap over every example tried. A found example is shrunk by hypothesis to a
minimal one.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from hypothesis import HealthCheck, Phase, find, settings
from hypothesis.errors import NoSuchExample, Unsatisfiable

from .exact import FLOAT

__all__ = ["SearchResult", "adversarial_search", "search_budget", "TOL"]

#: Relative tolerance of a float64 violation (far above the ~1e-13 error of exact solves).
TOL = 1e-9


@dataclass
class SearchResult:
    """What a search saw: examples tried, the worst relative gap, the minimal violation."""

    n_examples: int
    worst_gap: float
    counterexample: dict[str, Any] | None
    lhs: float | None = None
    rhs: float | None = None

    @property
    def violated(self) -> bool:
        """Whether a violation was found."""
        return self.counterexample is not None


def search_budget(factor: float = 1.0) -> int:
    """Examples per search: the loaded profile's ``max_examples`` times ``factor``."""
    return max(10, int(settings.default.max_examples * factor))


def _rel(lhs: float, rhs: float) -> float:
    return (lhs - rhs) / (1.0 + abs(lhs) + abs(rhs))


def adversarial_search(
    strategy,
    gap: Callable[[dict[str, Any], Any], tuple[float, float]],
    *,
    max_examples: int | None = None,
    tol: float = TOL,
) -> SearchResult:
    """Search ``strategy`` for an example violating ``lhs <= rhs``; shrink it if found."""
    n = search_budget() if max_examples is None else max_examples
    seen = {"n": 0, "worst": -math.inf}

    def violated(example: dict[str, Any]) -> bool:
        lhs, rhs = gap(example, FLOAT)
        lhs, rhs = float(lhs), float(rhs)
        rel = _rel(lhs, rhs)
        seen["n"] += 1
        seen["worst"] = max(seen["worst"], rel)
        return rel > tol

    s = settings(
        settings.default,
        max_examples=n,
        database=None,
        deadline=None,
        phases=[Phase.explicit, Phase.generate, Phase.shrink],
        suppress_health_check=list(HealthCheck),
    )
    try:
        ex = find(strategy, violated, settings=s)
    except (NoSuchExample, Unsatisfiable):
        return SearchResult(seen["n"], seen["worst"], None)
    lhs, rhs = gap(ex, FLOAT)
    return SearchResult(seen["n"], seen["worst"], ex, float(lhs), float(rhs))
