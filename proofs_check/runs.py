"""``lexisafe_tabular`` as the checks run it: thresholds no policy can meet are part of what
some checks measure, so they are recorded with the run rather than printed.

``alg.fixed_point`` has instances whose ``kappa`` is unreachable by construction, and the
paper-regime sweeps (``rates.sweeps``) run LexiSafe on empirical models whose data-value
estimate ``C_hat`` cannot reach ``kappa``. ``lexi_tabular.lexisafe_tabular`` says so with an
``InfeasibleThresholdWarning`` (which costs it one least-value program per cost); here that
warning becomes the tuple of unreachable cost indices returned beside the result, which the
sweeps keep in their run tables (``kappa_unreachable``) and the fixed-point check logs.
Any other warning of the run is passed on unchanged.
"""

from __future__ import annotations

import logging
import warnings
from typing import Any

from lexi_tabular import errors as _errors
from lexi_tabular.algorithms import lexisafe_tabular

__all__ = ["lexisafe_run", "INFEASIBLE_WARNING"]

log = logging.getLogger(__name__)

#: ``lexi_tabular``'s warning of unreachable thresholds (``None`` in versions without it).
INFEASIBLE_WARNING: type[Warning] | None = getattr(_errors, "InfeasibleThresholdWarning", None)


def lexisafe_run(model: Any, pi_b: Any, **kw: Any) -> tuple[Any, tuple[int, ...]]:
    """``(lexisafe_tabular(model, pi_b, **kw), unreachable)``: ``unreachable`` holds the
    cost indices whose ``kappa`` no policy in ``Support(pi_b)`` meets, as the library's
    ``InfeasibleThresholdWarning`` reported them (empty when none, or when the library does
    not check)."""
    if INFEASIBLE_WARNING is None:
        return lexisafe_tabular(model, pi_b, **kw), ()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", INFEASIBLE_WARNING)
        res = lexisafe_tabular(model, pi_b, **kw)
    unreachable: list[int] = []
    for w in caught:
        if issubclass(w.category, INFEASIBLE_WARNING):
            unreachable += [int(j) for j in getattr(w.message, "costs", ())]
        else:  # not ours to handle: pass it on as it was
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno, source=w.source)
    return res, tuple(sorted(set(unreachable)))
