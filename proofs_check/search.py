"""Adversarial search for a violation of an inequality, with hypothesis doing the shrinking.

A check supplies a strategy of examples and a function ``gap(example, backend) -> (lhs, rhs)``
for a claim ``lhs <= rhs``. :func:`adversarial_search` runs ``hypothesis.find`` for an
example with ``lhs > rhs + tol * (1 + |lhs| + |rhs|)`` under the project's hypothesis
profile, recording the worst relative gap over every example tried. A found example is
shrunk by hypothesis to a minimal one. A gap that is not a finite number (``lhs`` or ``rhs``
NaN or infinite: ``NaN > tol`` is false, so it would count as no violation) is an error,
:class:`NonFiniteGapError`, naming the search's key (the claim id) and the example, never a
pass.

Determinism. The profile is :func:`proofs_check.settings.hypothesis_settings` (chosen by
``LEXISAFE_PROFILE``, default ``ci``), the same whether or not pytest's root ``conftest.py``
loaded it (``python -m proofs_check`` does not). Under a derandomized profile every search is
given its own fixed seed, ``sha256(key)``, with ``key`` the claim id
(``find(random=Random(seed))``, which decorates hypothesis's inner test with ``@seed``):
hypothesis's own derandomization hashes the source of the test function, which for ``find``
is one shared inner function. So the examples tried, the counts and the worst gaps are the
same in every process, whatever ``PYTHONHASHSEED``. ``thorough`` stays randomized.
"""

from __future__ import annotations

import contextlib
import hashlib
import math
import random as _random
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

from hypothesis import HealthCheck, Phase, find, settings
from hypothesis.errors import NoSuchExample, Unsatisfiable

from .exact import FLOAT
from .settings import hypothesis_settings

__all__ = [
    "NonFiniteGapError",
    "SearchResult",
    "adversarial_search",
    "search_budget",
    "TOL",
    "stable_seed",
]

#: Relative tolerance of a float64 violation (far above the ~1e-13 error of exact solves).
TOL = 1e-9


class NonFiniteGapError(ArithmeticError):
    """A gap function returned a NaN or infinite ``lhs`` or ``rhs``: the inequality is not
    decided on that example. The message names the search's key (the claim id) and the
    example; ``example`` holds it."""

    def __init__(self, key: str, example: dict[str, Any], lhs: float, rhs: float):
        super().__init__(
            f"{key}: the gap is not finite (lhs = {lhs!r}, rhs = {rhs!r}) on the example "
            f"{_describe(example)}: a NaN or infinite gap is an error, never a pass"
        )
        self.key, self.example, self.lhs, self.rhs = key, example, lhs, rhs


def _describe(example: Any, width: int = 400) -> str:
    """A short description of an example: its model's size and discount and its other keys,
    else its repr, cut at ``width`` characters."""
    if isinstance(example, dict) and hasattr(example.get("m"), "S"):
        m = example["m"]
        rest = ", ".join(sorted(k for k in example if k != "m"))
        text = f"S={m.S}, A={m.A}, gamma={m.gamma:.6g} with {rest}: {example!r}"
    else:
        text = repr(example)
    return text if len(text) <= width else text[: width - 3] + "..."


@dataclass
class SearchResult:
    """What a search saw: examples tried, the worst relative gap, the minimal violation, and
    the relative gap ``(lhs - rhs) / (1 + |lhs| + |rhs|)`` of every example in the order
    tried (``gaps``, generation then shrinking; what the report plots)."""

    n_examples: int
    worst_gap: float
    counterexample: dict[str, Any] | None
    lhs: float | None = None
    rhs: float | None = None
    gaps: list[float] = field(default_factory=list)
    #: the ``keep`` examples with the largest relative gap, ``(gap, example)``, largest first
    #: (examples with ``lhs = rhs = 0`` are not kept)
    best: list[tuple[float, dict[str, Any]]] = field(default_factory=list)

    @property
    def violated(self) -> bool:
        """Whether a violation was found."""
        return self.counterexample is not None


def stable_seed(key: str) -> int:
    """A 64-bit seed from ``key``, the same in every process (``hash()`` is salted)."""
    return int.from_bytes(hashlib.sha256(key.encode()).digest()[:8], "big")


_PRIVATE_CACHE: dict = {}


@contextlib.contextmanager
def _no_local_constants() -> Iterator[None]:
    """Run hypothesis without the local-module constants pool (module doc).

    Uses hypothesis internals (``hypothesis.internal.conjecture.providers``); if they are not
    there (another version), nothing is patched and ``test_determinism.py`` says whether the
    ledger is still the same across processes."""
    try:
        from hypothesis.internal.conjecture import providers as pv
    except ImportError:  # pragma: no cover
        yield
        return
    if not hasattr(pv, "_get_local_constants") or not hasattr(pv, "CONSTANTS_CACHE"):
        yield  # pragma: no cover
        return
    empty = pv.Constants(
        integers=pv.SortedSet(),
        floats=pv.SortedSet(key=pv.float_to_int),
        bytes=pv.SortedSet(),
        strings=pv.SortedSet(),
    )
    saved = pv._get_local_constants, pv.CONSTANTS_CACHE
    pv._get_local_constants, pv.CONSTANTS_CACHE = (lambda: empty), _PRIVATE_CACHE
    try:
        yield
    finally:
        pv._get_local_constants, pv.CONSTANTS_CACHE = saved


def search_budget(factor: float = 1.0) -> int:
    """Examples per search: the profile's ``max_examples`` times ``factor``."""
    return max(10, int(hypothesis_settings().max_examples * factor))


def _rel(lhs: float, rhs: float) -> float:
    return (lhs - rhs) / (1.0 + abs(lhs) + abs(rhs))


def adversarial_search(
    strategy,
    gap: Callable[[dict[str, Any], Any], tuple[float, float]],
    *,
    max_examples: int | None = None,
    tol: float = TOL,
    key: str | None = None,
    keep: int = 0,
) -> SearchResult:
    """Search ``strategy`` for an example violating ``lhs <= rhs``; shrink it if found.

    ``key`` (default: the gap's qualified name and the strategy's repr) fixes the seed of
    the search under a derandomized profile (module doc). ``keep``: how many of the examples
    with the largest relative gap to return in ``best`` (the starts of a targeted search).

    Raises:
        NonFiniteGapError: the gap is NaN or infinite on an example (shrunk by hypothesis to
            a minimal one); it names ``key`` and the example."""
    n = search_budget() if max_examples is None else max_examples
    if key is None:
        key = f"{gap.__module__}.{gap.__qualname__}|{strategy!r}"
    seen: dict[str, Any] = {"n": 0, "worst": -math.inf}
    gaps: list[float] = []
    best: list[tuple[float, dict[str, Any]]] = []

    def violated(example: dict[str, Any]) -> bool:
        lhs, rhs = gap(example, FLOAT)
        lhs, rhs = float(lhs), float(rhs)
        if not (math.isfinite(lhs) and math.isfinite(rhs)):
            raise NonFiniteGapError(key, example, lhs, rhs)
        rel = _rel(lhs, rhs)
        seen["n"] += 1
        seen["worst"] = max(seen["worst"], rel)
        gaps.append(rel)
        if keep and math.isfinite(rel) and (lhs != 0 or rhs != 0):  # 0 <= 0 teaches nothing
            best.append((rel, example))
            best.sort(key=lambda t: -t[0])
            del best[keep:]
        return rel > tol

    base = hypothesis_settings()
    s = settings(
        base,
        max_examples=n,
        database=None,
        deadline=None,
        phases=[Phase.explicit, Phase.generate, Phase.shrink],
        suppress_health_check=list(HealthCheck),
    )
    try:
        rnd = _random.Random(stable_seed(key)) if base.derandomize else None
        with _no_local_constants() if base.derandomize else contextlib.nullcontext():
            ex = find(strategy, violated, settings=s, random=rnd)
    except (NoSuchExample, Unsatisfiable):
        return SearchResult(seen["n"], seen["worst"], None, gaps=gaps, best=best)
    lhs, rhs = gap(ex, FLOAT)
    return SearchResult(seen["n"], seen["worst"], ex, float(lhs), float(rhs), gaps, best)
