"""The check of ``def1.cmdp_as_lexicographic``: definition_1 / definition_3 as printed
against the CMDP eq_2, by exact LPs (``lexi_tabular.solvers``)."""

from __future__ import annotations

import dataclasses

import numpy as np

from lexi_tabular.generators import garnet
from lexi_tabular.solvers import solve_cmdp, solve_lexicographic

from .common import Measurement

__all__ = ["measure_cmdp_as_lexicographic"]


def measure_cmdp_as_lexicographic() -> Measurement:
    """On 5 garnets (S=6, A=3, K=2, gamma=0.9) with thresholds midway between a jointly
    feasible point and the unconstrained optimum: ``holds`` iff the lexicographic sequence
    as printed (stages range over ``{J_cj <= kappa_j}``) and the CMDP agree in ``J_r`` to
    1e-6 relative; the figure adds the gap of the strict-priority reading (each stage held
    at its argmin)."""
    gaps, strict = [], []
    for seed in range(5):
        m0 = garnet(6, 3, 3, 2, 0.9, rng=seed)
        # thresholds midway between a jointly feasible point and the unconstrained optimum
        low = solve_cmdp(m0, maximize=-(m0.c[0] + m0.c[1]), constraints={})
        un = solve_cmdp(m0, maximize="reward", constraints={})
        kap = 0.5 * (np.asarray(low.J_c) + np.asarray(un.J_c))
        m = dataclasses.replace(m0, kappa=kap)
        cm = solve_cmdp(m, maximize="reward")
        lx = solve_lexicographic(m)
        gaps.append(abs(cm.J_r - lx.solution.J_r) / (1 + abs(cm.J_r)))
        st = solve_lexicographic(m, kappa=np.full(2, -np.inf), on_infeasible="relax")
        strict.append(abs(cm.J_r - st.solution.J_r))
    worst = max(gaps)
    verdict = "holds" if worst < 1e-6 else "refuted"
    fig = (
        f"definition_3 as printed (Pi_j = {{J_cj <= kappa_j}}) vs the CMDP eq_2 on 5 "
        f"garnets (S=6, A=3, K=2): max relative |J_r gap| = {worst:.2g}; the strict-priority "
        f"reading (each stage held at its argmin) differs from the CMDP optimum in J_r by "
        f"{min(strict):.3g} to {max(strict):.3g}"
    )
    return Measurement(
        verdict,
        fig,
        "exact LPs (lexi_tabular.solvers, HiGHS)",
        {
            "gaps": gaps,
            "strict_loss": strict,
            "value_name": "relative |J_r gap|, definition_3 as printed vs the CMDP",
            "cases": [
                dict(label=f"garnet seed {k}", value=float(g), limit=1e-6, ok=bool(g < 1e-6))
                for k, g in enumerate(gaps)
            ],
        },
    )
