"""The checks of the rate claims: adapters from the measurements of ``proofs_check.rates``
(their procedures are in its modules' docstrings) to ledger :class:`~.common.Measurement`.

The row's ``evidence`` is the evidence JSON's tracked name when that file exists (the
committed evidence), else where this run wrote it (``proofs_check.outputs``); ``details``
has ``written``, the paths of this run's evidence, plot and run table."""

from __future__ import annotations

from collections.abc import Callable

from ..outputs import evidence_name
from .common import Measurement

__all__ = ["rate_check", "measure_network_factor", "with_drawn_fits"]


def rate_check(claim_id: str, regime: str = "headline") -> Callable[[], Measurement]:
    """A rate claim measured by ``proofs_check.rates.measured(claim_id)``:
    ``regime="headline"`` is the limit regime (the quantity as stated, estimation error
    only); ``"paper"`` the total error (infinite-data bias + estimation) of the paper's
    algorithm (xi = 0.7, beta = 1, on the empirical model) against the exact optimum.
    ``details`` carry the paper's prediction (``proofs_check.rates.predictions``) and the
    rule."""

    def check() -> Measurement:
        from ..rates import measured

        res = measured(claim_id)
        if regime == "headline":
            verdict = res["verdict"]
            figure = f"{res['regime']}: {res['figure']}"
        else:
            verdict = res["paper_regime_verdict"]
            paper = [c for c in res["components"] if c["role"] == "paper_total"]
            order = {"inconsistent": 0, "inconclusive": 1, "consistent": 2}
            bad = sorted(
                [c for c in paper if c["verdict"] != "consistent"] or paper,
                key=lambda c: order[c["verdict"]],
            )  # what decides the verdict first
            figure = f"{res['paper_regime']}: " + "; ".join(_line(c) for c in bad[:3])
            figure += _terms(res)
        details = {
            "prediction": res.get("prediction"),
            "rule": res.get("rule"),
            "plot": res.get("plot"),
            "csv": res.get("csv"),
            "regime": regime,
            "written": res["written"],
        }
        name = evidence_name(res["written"]["evidence"], res.get("evidence"))
        row_id = claim_id if regime == "headline" else f"{claim_id}.paper_regime"
        return Measurement(verdict, with_drawn_fits(row_id, figure, res), name, details)

    return check


def with_drawn_fits(row_id: str, figure: str, evidence: dict) -> str:
    """``figure`` with every fit that the row's headline PNG draws (``rates.headline.figure_fits``:
    a row of the exponent summary or a log-log panel) and that it does not already carry
    (name and exponent, ``rates.headline.carries``) appended, so the text says all the PNG shows."""
    from ..rates.headline import carries, figure_fits

    parts = figure_fits({"id": row_id}, evidence)
    drawn = {id(f): f for f in parts["summary"] + parts["panels"]}
    missing = [f.figure() for f in drawn.values() if not carries(figure, f)]
    return figure + ("; also drawn: " + "; ".join(missing) if missing else "")


def _line(c: dict) -> str:
    """One component: exponent [CI] vs claimed -> verdict, and the floor when it decided."""
    line = (
        f"{c['name']} {c['knob']}: exponent {c['slope']:.3g} "
        f"[{c['ci'][0]:.3g}, {c['ci'][1]:.3g}] vs {c['claimed']:g} -> {c['verdict']}"
    )
    fl = (c.get("extra") or {}).get("floor") or {}
    if fl.get("flagged"):
        size = fl.get("in_bound_units")
        line += f" (floor {fl['value_at_max']:.3g}" + (
            f" = {size:.3g} x the bound with constant 1)" if size is not None else ")"
        )
    return line


def _terms(res: dict) -> str:
    """The paper regime's total = bias + estimation at the largest |D| of the first sweep
    (theorem_1, theorem_2: ``measures._decomposition``), else nothing."""
    rows = res.get("decomposition") or []
    if not rows:
        return ""
    last = [r for r in rows if r["sweep"] == rows[0]["sweep"]][-1]
    return (
        f". At |D| = {last['N']} ({last['sweep']}): signed total {last['total_signed']:.3g} = "
        f"bias {last['bias']:.3g} + estimation {last['estimation']:.3g} (Support(pi_b) "
        f"comparator {last['total_support']:.3g}, unrestricted {last['total_unrestricted']:.3g})"
    )


def measure_network_factor() -> Measurement:
    """``thm1.network_factor``: the deep critic's error against d_theta L log d_theta at a
    fixed |D| (``proofs_check.rates.network``; the procedure is in its docstring)."""
    from ..rates.network import measured_network_factor

    r = measured_network_factor()
    return Measurement(
        r["verdict"],
        with_drawn_fits("thm1.network_factor", f"{r['regime']}: {r['figure']}", r),
        evidence_name(r["written"]["evidence"], r.get("evidence")),
        {
            "plot": r["plot"],
            "csv": r["csv"],
            "factor_comparison": r["factor_comparison"],
            "regime": "headline",
            "written": r["written"],
        },
    )
