"""Random generators from seeds: the one rule every sampler and generator of ``lexi_tabular``
uses.

Every function that samples takes ``rng``: a ``numpy.random.Generator`` (used as it is) or a
seed that ``numpy.random.default_rng`` accepts (an integer, a sequence of integers, a
``SeedSequence``); it never touches global state. ``None`` is not a seed, and neither is a
``bool``: ``True`` would silently mean the seed 1, so both are rejected. An integer seed is
recorded (``seed_of``) so that models and datasets can say how they were drawn.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["as_rng", "seed_of"]


def _reject_bool(rng: Any) -> None:
    if isinstance(rng, (bool, np.bool_)):
        raise TypeError(f"rng = {rng!r}: a bool is not a seed; pass an integer or a Generator")


def as_rng(rng: Any) -> np.random.Generator:
    """A ``numpy.random.Generator`` from a generator or a seed (never global state).

    Raises ``ValueError`` for ``None`` and ``TypeError`` for a ``bool``.
    """
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None:
        raise ValueError("rng: pass a numpy.random.Generator or an integer seed")
    _reject_bool(rng)
    return np.random.default_rng(rng)


def seed_of(rng: Any) -> int | None:
    """The integer seed behind ``rng`` if one was given, else ``None`` (a generator, a
    sequence seed, a ``SeedSequence``, or ``None`` for a model that draws nothing).

    Raises ``TypeError`` for a ``bool``, as ``as_rng`` does.
    """
    _reject_bool(rng)
    if isinstance(rng, (int, np.integer)):
        return int(rng)
    return None
