"""Checks of the algorithms' printed objectives and multiplier update (exact, tabular).

``alg.loss_signs``: for each printed policy objective ``E_{(s,a)~D}[w log pi(a|s)]`` (to be
maximised or minimised as printed), the first-order change of ``J_c`` (cost phase) or
``J_r`` (reward phase) along its update direction on tabular logits at ``theta = log pi_b``,
with the exact critics of ``pi_b`` (the ``xi = 1/2`` regime of IQL). Intent: the cost
phase lowers ``J_c``, the reward phase raises ``J_r``.

``alg.lambda_update``: what the batch quantity of ``alg:lexisafe_multi_single_theta_clean L9``,
``C_hat = mean_{s in B} V^c_eta(s)``, estimates: ``E[C_hat] = E_{s~d^{pi_b}}[V^c(s)]``, a
number fixed by the data (IQL critics never see the trained policy), against
``J_c(pi) = E_{tau~pi}[C(tau)] = d0 @ V^pi_c`` that the paper says it estimates.

:func:`measure_loss_signs` and :func:`measure_lambda_update` are the checks of these two
claims (``checks.registry.CHECKS``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from hypothesis import strategies as st

import lexi_tabular.evaluation as ev
from lexi_tabular.algorithms import tabular_iql
from lexi_tabular.strategies import cmdps, policies

from ..exact import load_counterexample
from ..search import adversarial_search, search_budget
from .common import Measurement, inequality_check, register_gap, store_counterexample


def register(f):
    """Record ``f`` as the gap of ``alg.loss_signs`` (for the stored counterexample)."""
    return register_gap("alg.loss_signs", f)


#: The printed policy objectives: (phase, exponent sign of beta*A in w, +1 maximise / -1
#: minimise E[w log pi], where printed). ``w = exp(sign * beta * A)``; a printed leading
#: minus inside the expectation is folded into the direction.
PRINTED: dict[str, tuple[str, float, float, str]] = {
    "pi_safe_display": (
        "cost",
        +1.0,
        +1.0,
        "pi_safe = argmax E_D[exp(beta_c A^c) log pi] (display before eq_8)",
    ),
    "L_c_eq8": (
        "cost",
        -1.0,
        +1.0,
        "theta <- theta - nu_c grad E_D[-exp(-beta_c A^c) log pi] (eq_8 and its loss)",
    ),
    "pi_perf_display": (
        "reward",
        +1.0,
        -1.0,
        "pi_perf = argmax E_D[-exp(beta_r A^r + lam A^c) log pi] (lambda_update)",
    ),
    "L_r_eq11": (
        "reward",
        +1.0,
        -1.0,
        "theta <- theta - nu_r grad E_D[exp(beta_r A^r - lam A^c) log pi] (eq_11)",
    ),
    "pi_perf_eq17": (
        "reward",
        +1.0,
        +1.0,
        "pi_perf = argmax E_D[exp(beta_r A^r - sum lam_j A^c_j) log pi] (eq_17)",
    ),
}


@st.composite
def loss_setting(draw, *, key: str, beta: float = 1.0):
    """``m`` (one cost), ``pi_b`` (full support), the weights ``w`` of objective ``key``."""
    phase, sgn, _, _ = PRINTED[key]
    m = draw(cmdps(min_S=1, max_S=4, min_A=2, max_A=3, min_K=1, max_K=1, max_gamma=0.95))
    pi_b = draw(policies(m.S, m.A, min_prob=0.05))
    nu = m.c[0] if phase == "cost" else m.r
    V, Q = ev.evaluate_nu(m, pi_b, nu)
    w = np.exp(sgn * beta * (Q - V[:, None]))
    return {
        "m": m,
        "pi_b": pi_b,
        "w": w,
        "nu": "c0" if phase == "cost" else "r",
        "key": key,
        "beta": beta,
    }


def directional_change(ex: dict[str, Any], be) -> Any:
    """``dJ/dt`` at ``t = 0`` along ``theta = log pi_b + t * g``, ``g`` the printed update
    direction of ``E_{s~d^{pi_b}, a~pi_b}[w log softmax(theta)]``; exact in ``be``."""
    m, pi_b, w = ex["m"], ex["pi_b"], ex["w"]
    direction = PRINTED[ex["key"]][2]
    d = be.occupancy(m, pi_b)
    d_s = d.sum(axis=1)
    w_bar = np.einsum("sa,sa->s", pi_b, w)
    g = direction * d_s[:, None] * pi_b * (w - w_bar[:, None])
    dpi = pi_b * (g - np.einsum("sa,sa->s", pi_b, g)[:, None])
    _, Q = be.values(m, pi_b, ex["nu"])
    return (d_s[:, None] * dpi * Q).sum() / (1 - be.gamma(m))


@register
def gap_wrong_direction(ex: dict[str, Any], be):
    """``(lhs, rhs)`` violated when the objective moves its signal the wrong way:
    cost phase ``dJ_c <= 0``; reward phase ``-dJ_r <= 0``."""
    dJ = directional_change(ex, be)
    return (dJ if ex["nu"] == "c0" else -dJ), be.zero()


@st.composite
def lambda_setting(draw):
    """``m`` (one cost) and a full-support behaviour policy."""
    m = draw(cmdps(min_S=1, max_S=4, min_A=1, max_A=3, min_K=1, max_K=1, max_gamma=0.95))
    return {"m": m, "pi_b": draw(policies(m.S, m.A, min_prob=0.05)), "nu": "c0"}


def gap_lambda_unbiased(ex: dict[str, Any], be):
    """``|E[C_hat] - J_c(pi_b)|`` with exact critics (xi = 1/2, the most favourable case, and
    pi = pi_b, the one policy whose cost the data could estimate): the claim is ``= 0``."""
    m, pi_b = ex["m"], ex["pi_b"]
    V, _ = be.values(m, pi_b, "c0")
    d_s = be.occupancy(m, pi_b).sum(axis=1)
    return abs((d_s * V).sum() - be.d0(m) @ V), be.zero()


# ----------------------------------------------------------------------------- the checks
def measure_loss_signs() -> Measurement:
    """``alg.loss_signs``: one search per printed objective for a first-order change in the
    wrong direction; ``refuted`` if any objective has one (the first such objective's minimal
    example is saved), else ``holds``."""
    results = {
        key: adversarial_search(
            loss_setting(key=key),
            gap_wrong_direction,
            max_examples=search_budget(1.0),
            key=f"alg.loss_signs:{key}",
        )
        for key in PRINTED
    }
    rows = {
        k: "wrong direction found" if res.violated else "intended direction held"
        for k, res in results.items()
    }
    wrong = [k for k, res in results.items() if res.violated]
    verdict = "refuted" if wrong else "holds"
    evidence = "search only"
    if wrong:
        k0 = wrong[0]
        res = results[k0]
        evidence = store_counterexample(
            "alg.loss_signs",
            res.counterexample,
            {
                "lhs": res.lhs,
                "rhs": res.rhs,
                "objective": k0,
                "inequality": "intended first-order change <= 0",
            },
        )
    figure = "; ".join(f"{k}: {v}" for k, v in rows.items())
    details: dict[str, Any] = {"per_objective": rows}
    if wrong:
        res = results[wrong[0]]
        details.update(lhs=res.lhs, rhs=res.rhs, inequality="intended first-order change <= 0")
    return Measurement(verdict, figure, evidence, details)


_lambda_search = inequality_check(
    "alg.lambda_update", lambda_setting(), gap_lambda_unbiased, what="E[C_hat] = J_c(pi_b)"
)


def measure_lambda_update() -> Measurement:
    """``alg.lambda_update``: the search of :func:`gap_lambda_unbiased`; when refuted, the
    figure adds what ``lambda`` does on the stored example with ``xi = 0.7`` and
    ``kappa = J_c(pi_b)``."""
    base = _lambda_search()
    if base.verdict != "refuted":
        return base
    ex, _ = load_counterexample("alg.lambda_update")
    m, pi_b = ex["m"], ex["pi_b"]
    vals = ev.evaluate(m, pi_b)
    d_s = vals.state_occupancy
    c_hat_07 = float(d_s @ tabular_iql(m, pi_b, nu=0, xi=0.7).V)
    kappa = float(vals.J_c[0])
    steps_, nu_lam = 10_000, 1e-4
    lam_T = max(0.0, steps_ * nu_lam * (c_hat_07 - kappa))
    fig = (
        f"{base.figure}; with xi = 0.7: E[C_hat] = {c_hat_07:.4g} vs J_c(pi_b) = "
        f"{kappa:.4g}; E[C_hat] does not depend on the trained policy, so with kappa = "
        f"J_c(pi_b) lambda moves linearly: lambda_T = {lam_T:.4g} after {steps_} steps "
        f"of nu_lam = {nu_lam}, whatever the policy does"
    )
    return Measurement("refuted", fig, base.evidence, base.details)
