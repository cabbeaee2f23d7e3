"""What a rate row's headline figure draws, read from its evidence, and whether the row's
figure text carries each fit: shared by the report (which draws the figure) and the rate
checks (which write the text)."""

from __future__ import annotations

from typing import Any

import numpy as np

from .fitting import Fit, fit_from_dict, has_points

__all__ = ["role_for", "components_of", "figure_fits", "carries"]


def role_for(row: dict[str, Any]) -> tuple[str, ...]:
    """The roles of the components a rate row's headline figure draws: the headline ones;
    the paper regime's total-error ones for a ``.paper_regime`` row; for a ``.deep`` row the
    paper regime's (the verdict), the corrected regime's and the tabular learners'
    (supplementary), as its evidence figure does. Evidence without roles (controls): all."""
    if row["id"].endswith(".deep"):
        return ("paper_total", "corrected_total", "supplementary")
    if row["id"].endswith(".paper_regime"):
        return ("paper_total",)
    return ("headline",)


def components_of(evidence: dict[str, Any], roles: tuple[str, ...]) -> list[dict[str, Any]]:
    """The evidence's components of the given roles (all of them where none has a role)."""
    comps = evidence.get("components", [])
    if not any("role" in c for c in comps):
        return list(comps)
    return [c for c in comps if c.get("role") in roles]


def figure_fits(row: dict[str, Any], evidence: dict[str, Any]) -> dict[str, list[Fit]]:
    """What the headline figure of a rate row draws, from its evidence: ``summary``, the
    components with a fitted exponent (one row each in the exponent summary); ``panels``,
    the components with a point to plot (one log-log panel each); ``left_out``, the
    components with neither (named, with the reason, in the figure's title)."""
    fits = [fit_from_dict(c) for c in components_of(evidence, role_for(row))]
    return dict(
        summary=[f for f in fits if np.isfinite(f.slope)],
        panels=[f for f in fits if has_points(f)],
        left_out=[f for f in fits if not np.isfinite(f.slope) and not has_points(f)],
    )


def carries(text: str, f: Fit) -> bool:
    """Whether a row's figure text carries the fit ``f``: its name and its exponent (as
    ``Fit.figure`` prints it, or the words "no exponent")."""
    value = f"{f.slope:.3g}" if np.isfinite(f.slope) else "no exponent"
    start = text.find(f.name)
    while start >= 0:
        if value in text[start + len(f.name) : start + len(f.name) + 120]:
            return True
        start = text.find(f.name, start + 1)
    return False
