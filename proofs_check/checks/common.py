"""Shared pieces of the checks: the measurement record, example strategies, the runner.

An *example* is a dict: ``m`` (the CMDP), policies (keys starting with ``pi``), arrays
(``Q_hat``, ...), numbers (``xi``, ``beta``) and the signal name ``nu`` (``"r"``, ``"c0"``).
Derived policies (the optimum, a greedy or AWR policy) are computed when the example is
drawn and stored in it, so a gap function needs only the backend's exact operations and
runs unchanged in float64 and in rational arithmetic.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from hypothesis import strategies as st

import lexi_tabular.evaluation as ev
from lexi_tabular.strategies import cmdps, policies, q_functions

from ..exact import (
    COUNTEREXAMPLE_DIR,
    FLOAT,
    awr_policy,
    expectile_values,
    load_counterexample,
    save_counterexample,
)
from ..maximise import BUILDERS, N_STARTS, stronger_searches
from ..outputs import REPO_ROOT, counterexample_path, evidence_name, rel_path
from ..search import TOL, adversarial_search, search_budget

__all__ = [
    "Measurement",
    "lemma_setting",
    "comparator_setting",
    "inequality_check",
    "GAPS",
    "register_gap",
    "rel_path",
    "REPO_ROOT",
    "store_counterexample",
    "sup",
    "v_hat",
]


@dataclass(frozen=True)
class Measurement:
    """A measured verdict, the figure behind it, and where the evidence is."""

    verdict: str
    figure: str
    evidence: str
    details: dict[str, Any] = field(default_factory=dict)


#: claim id -> gap function, for re-checking stored counterexamples exactly.
GAPS: dict[str, Callable] = {}


def register_gap(claim_id: str, gap: Callable) -> Callable:
    """Record ``gap`` as the one that decides ``claim_id``."""
    GAPS[claim_id] = gap
    return gap


def sup(x: np.ndarray) -> Any:
    """``max |x|`` (sup norm) in any arithmetic."""
    return np.abs(x).max()


def v_hat(ex: dict[str, Any], Q: np.ndarray, kind: str) -> np.ndarray:
    """The state value an estimate ``Q`` induces: ``"pi"``: ``E_{a~pi*} Q`` (the proof's
    ``V_hat``); ``"iql"``: the ``xi``-expectile of ``Q(s, .)`` under ``pi_b`` (eq_4 / eq_6)."""
    if kind == "pi":
        return np.einsum("sa,sa->s", ex["pi_star"], Q)
    return expectile_values(Q, ex["pi_b"], ex["xi"])


# ----------------------------------------------------------------------------- strategies
_SMALL = dict(min_S=1, max_S=4, min_A=1, max_A=3, max_gamma=0.95)

#: Scales of the critic error ``delta = Q_hat - Q``: the paper's steps quantify over every
#: ``Q_hat`` in the class, and the exact critic (``delta = 0``) and nearly exact ones are where
#: the dropped terms of a step show; drawing the scale from this list makes them frequent
#: (hypothesis shrinks towards the first entry, 0) instead of rare float coincidences.
DELTA_SCALES = (0.0, 1e-3, 0.1, 1.0)


def _delta(draw, S: int, A: int, bound: float) -> np.ndarray:
    scale = draw(st.sampled_from(DELTA_SCALES))
    return scale * draw(q_functions(S, A, bound=bound))


def lemma_example(m, pi, pi_b, delta, Q1=None, Q2=None) -> dict[str, Any]:
    """The example of :func:`lemma_setting` from its inputs: ``Q_hat = Q^pi + delta``."""
    _, Q = ev.evaluate_nu(m, pi, m.r)
    ex = {"m": m, "pi": pi, "pi_b": pi_b, "nu": "r", "Q_hat": Q + delta}
    if Q1 is not None:
        ex["Q1"], ex["Q2"] = Q1, Q2
    return ex


@st.composite
def lemma_setting(
    draw, *, two_q: bool = False, delta_bound: float = 5.0, min_S: int = 1, max_S: int = 4
):
    """``m, pi, pi_b`` (full support, so assumption_1 holds), ``Q_hat = Q^pi + delta``
    (:func:`lemma_example`); ``min_S``, ``max_S``: the model sizes (the larger searches of
    ``proofs_check.maximise``)."""
    m = draw(cmdps(min_K=0, max_K=0, **{**_SMALL, "min_S": min_S, "max_S": max_S}))
    pi = draw(policies(m.S, m.A))
    pi_b = draw(policies(m.S, m.A, min_prob=0.05 if m.A <= 10 else 0.0))
    delta = _delta(draw, m.S, m.A, delta_bound)
    Q1 = Q2 = None
    if two_q:
        Q1 = draw(q_functions(m.S, m.A, bound=delta_bound))
        Q2 = draw(q_functions(m.S, m.A, bound=delta_bound))
    return lemma_example(m, pi, pi_b, delta, Q1, Q2)


def optimum(m, nu: str) -> np.ndarray:
    """The optimal policy of signal ``nu`` (policy iteration; max reward, min cost)."""
    maximize = nu == "r"
    p_star, _ = ev.policy_iteration(m, m.r if maximize else m.c[0], maximize=maximize)
    return p_star


def comparator_example(
    m,
    pi_b,
    delta,
    *,
    nu: str = "c0",
    pi_safe: str = "arbitrary",
    pi_star: str = "optimal",
    beta: float = 1.0,
    xi: float = 0.7,
    p_star=None,
    p_safe=None,
) -> dict[str, Any]:
    """The example of :func:`comparator_setting` from its inputs (``p_star`` / ``p_safe``:
    the drawn policies where ``pi_star`` / ``pi_safe`` is ``"arbitrary"``)."""
    maximize = nu == "r"
    sig = m.r if maximize else m.c[0]
    if pi_star == "optimal":
        p_star = optimum(m, nu)
    _, Q_star = ev.evaluate_nu(m, p_star, sig)
    Q_hat = Q_star + delta
    ex = {"m": m, "pi_star": p_star, "pi_b": pi_b, "Q_hat": Q_hat, "nu": nu, "xi": xi, "beta": beta}
    if pi_safe == "arbitrary":
        ex["pi_safe"] = p_safe
    elif pi_safe == "greedy":
        ex["pi_safe"] = ev.greedy_policy(Q_hat, maximize=maximize)
    elif pi_safe == "behaviour":
        ex["pi_safe"] = pi_b
    else:
        A_hat = Q_hat - v_hat(ex, Q_hat, "iql")[:, None]
        ex["pi_safe"] = awr_policy(pi_b, A_hat if maximize else -A_hat, beta)
    return ex


@st.composite
def comparator_setting(
    draw,
    *,
    nu: str = "c0",
    pi_safe: str = "arbitrary",
    pi_star: str = "optimal",
    beta: float = 1.0,
    xi: float = 0.7,
    delta_bound: float = 5.0,
    min_S: int = 1,
    max_S: int = 4,
):
    """The setting of theorem_1 (``nu = "c0"``, minimise) or theorem_2 (``nu = "r"``).

    ``pi_star``: ``"optimal"`` (policy iteration: the optimum of definition_1 with the KL
    ball large enough to be inactive) or ``"arbitrary"``. ``Q_hat = Q^{pi*} + delta``.
    ``pi_safe``: ``"arbitrary"``, ``"greedy"`` (greedy in ``Q_hat``), ``"behaviour"``
    (``pi_b``) or ``"awr"`` (IQL's policy extraction: ``pi_b exp(beta A_hat)`` normalised,
    ``A_hat = Q_hat - V_hat_iql``, with the sign that lowers cost / raises reward).
    Built by :func:`comparator_example`; ``min_S``, ``max_S``: the model sizes.
    """
    m = draw(cmdps(min_K=1, max_K=1, **{**_SMALL, "min_S": min_S, "max_S": max_S}))
    p_star = draw(policies(m.S, m.A)) if pi_star != "optimal" else None
    pi_b = draw(policies(m.S, m.A, min_prob=0.05))
    delta = _delta(draw, m.S, m.A, delta_bound)
    p_safe = draw(policies(m.S, m.A)) if pi_safe == "arbitrary" else None
    return comparator_example(
        m,
        pi_b,
        delta,
        nu=nu,
        pi_safe=pi_safe,
        pi_star=pi_star,
        beta=beta,
        xi=xi,
        p_star=p_star,
        p_safe=p_safe,
    )


# ----------------------------------------------------------------------------- runner
def store_counterexample(claim_id: str, example: dict[str, Any], meta: dict[str, Any]) -> str:
    """Write a found counterexample where ``proofs_check.outputs`` says (the tracked
    ``counterexamples/<claim_id>.json`` only with ``LEXISAFE_WRITE_COUNTEREXAMPLES=1``, else
    the run's results directory) and return the name the verdict row gives as evidence: the
    stored, tracked file when there is one (the recorded counterexample, which every run
    re-checks), else the file just written."""
    return _store(claim_id, example, meta)[0]


def _store(claim_id: str, example: dict[str, Any], meta: dict[str, Any]) -> tuple[str, str]:
    """:func:`store_counterexample`'s name and the path written."""
    path = save_counterexample(claim_id, example, meta, counterexample_path(claim_id).parent)
    return evidence_name(path), str(path)


def _shape(ex: dict[str, Any]) -> str:
    if "m" not in ex:
        return "parameters " + ", ".join(f"{k}={v:.4g}" for k, v in sorted(ex.items()))
    m = ex["m"]
    return f"S={m.S}, A={m.A}, gamma={m.gamma:.4g}"


def _stored_violation(claim_id: str, gap: Callable) -> tuple[float, float] | None:
    """``(lhs, rhs)`` of the stored counterexample of ``claim_id`` if it still violates the
    claim (float64, same tolerance as the search), else ``None``. A counterexample, once
    found, refutes the claim whatever a later search's luck; ``test_counterexamples.py``
    re-checks every stored one exactly."""
    if not (COUNTEREXAMPLE_DIR / f"{claim_id}.json").exists():
        return None
    ex, _ = load_counterexample(claim_id)
    lhs, rhs = (float(v) for v in gap(ex, FLOAT))
    return (lhs, rhs) if (lhs - rhs) / (1.0 + abs(lhs) + abs(rhs)) > TOL else None


def inequality_check(
    claim_id: str,
    strategy,
    gap: Callable,
    *,
    budget: float = 2.0,
    what: str = "lhs <= rhs",
    sides: tuple[str, str] | None = None,
) -> Callable[[], Measurement]:
    """A check function: adversarial search of ``gap`` over ``strategy``.

    ``what``: the inequality ``gap`` tests, as the texts print it; ``sides``: what its two
    values are (e.g. squared norms, where the gap squares both sides of the printed
    statement), named beside the numbers in the figure text and on the figure.

    No violation: ``holds`` (how many examples, the worst relative gap). A violation: the
    minimal example is written by :func:`store_counterexample` (the tracked
    ``counterexamples/<claim_id>.json`` only with ``LEXISAFE_WRITE_COUNTEREXAMPLES=1``) and the
    verdict is ``refuted``.
    """
    register_gap(claim_id, gap)
    named = {} if sides is None else {"sides": list(sides)}

    def violation(lhs: float, rhs: float) -> str:
        if sides is None:
            return f"lhs = {lhs:.6g} > rhs = {rhs:.6g}"
        return f"lhs {sides[0]} = {lhs:.6g} > rhs {sides[1]} = {rhs:.6g}"

    def check() -> Measurement:
        res = adversarial_search(
            strategy, gap, max_examples=search_budget(budget), key=claim_id, keep=4 * N_STARTS
        )
        more = None
        if not res.violated and _stored_violation(claim_id, gap) is None:
            more = stronger_searches(claim_id, strategy, gap, res.best, budget)
            found = more["large"] if more["large"] is not None and more["large"].violated else None
            tgt = more["targeted"]
            if found is None and tgt is not None and tgt["violation"] is not None:
                found = tgt
            if found is not None:
                if isinstance(found, dict):
                    cex, lhs, rhs, how = found["violation"], found["lhs"], found["rhs"], "targeted"
                else:
                    cex, lhs, rhs, how = found.counterexample, found.lhs, found.rhs, "S<=20"
                evidence, written = _store(
                    claim_id, cex, {"lhs": lhs, "rhs": rhs, "inequality": what, "found_by": how}
                )
                return Measurement(
                    "refuted",
                    f"{violation(lhs, rhs)} on {_shape(cex)} (found by the {how} "
                    f"search after {res.n_examples} small examples)",
                    evidence,
                    {
                        "lhs": lhs,
                        "rhs": rhs,
                        "n_examples": res.n_examples,
                        "inequality": what,
                        "gaps": res.gaps,
                        "counterexample_written": written,
                        **named,
                    },
                )
        if not res.violated:
            stored = _stored_violation(claim_id, gap)
            if stored is not None:
                lhs, rhs = stored
                return Measurement(
                    "refuted",
                    f"stored counterexample re-checked: {violation(lhs, rhs)}; "
                    f"this run's search found no new one in {res.n_examples} examples",
                    rel_path(COUNTEREXAMPLE_DIR / f"{claim_id}.json"),
                    {
                        "lhs": lhs,
                        "rhs": rhs,
                        "n_examples": res.n_examples,
                        "stored": True,
                        "inequality": what,
                        "gaps": res.gaps,
                        **named,
                    },
                )
            extra, details = "", {}
            if more is not None:
                lg, tg = more["large"], more["targeted"]
                if lg is not None:
                    extra += f"; S in 5..20: {lg.n_examples} examples (worst {lg.worst_gap:.3g})"
                    details["large"] = {"n_examples": lg.n_examples, "worst_gap": lg.worst_gap}
                if tg is not None and tg["supported"]:
                    ratio = tg["best_ratio"]
                    extra += (
                        f"; targeted maximisation ({tg['n_evals']} evaluations from the best "
                        f"examples): best gap {tg['best_gap']:.3g}, best lhs/rhs {ratio:.6g}"
                    )
                    details["targeted"] = {k: tg[k] for k in ("best_gap", "best_ratio", "n_evals")}
            return Measurement(
                "holds",
                f"no violation of {what} in {res.n_examples} adversarial examples "
                f"(worst (lhs-rhs)/(1+|lhs|+|rhs|) = {res.worst_gap:.3g}){extra}",
                f"hypothesis search, profile budget {search_budget(budget)} examples"
                + (
                    ", then the larger-model and targeted searches of proofs_check.maximise"
                    if more is not None
                    else ""
                ),
                {
                    "n_examples": res.n_examples,
                    "worst_gap": res.worst_gap,
                    "inequality": what,
                    "gaps": res.gaps,
                    **details,
                },
            )
        evidence, written = _store(
            claim_id, res.counterexample, {"lhs": res.lhs, "rhs": res.rhs, "inequality": what}
        )
        return Measurement(
            "refuted",
            f"{violation(res.lhs, res.rhs)} on {_shape(res.counterexample)} "
            f"(minimal, after {res.n_examples} examples)",
            evidence,
            {
                "lhs": res.lhs,
                "rhs": res.rhs,
                "n_examples": res.n_examples,
                "inequality": what,
                "gaps": res.gaps,
                "counterexample_written": written,
                **named,
            },
        )

    return check


BUILDERS.update(lemma_example=lemma_example, comparator_example=comparator_example)
