"""The exact steps of the proofs of lemma_1, theorem_1 and theorem_2, and the controls.

Each ``gap_*`` function takes an example and a backend and returns ``(lhs, rhs)`` of the
inequality as the paper prints it (identities are checked as ``|lhs - rhs| <= 0``). They use
only the backend's exact operations, so the same function searches in float64 and re-checks
a stored counterexample in rational arithmetic.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from hypothesis import strategies as st

from .common import sup, v_hat

Ex = dict[str, Any]


def _J(be, m, pi, which):
    V, Q = be.values(m, pi, which)
    return be.d0(m) @ V, V, Q


# ----------------------------------------------------------------------------- lemma_1
def gap_contraction(ex: Ex, be, factor: str = "gamma"):
    """lemma_1 proof: ``||T^pi Q1 - T^pi Q2||_inf <= gamma ||Q1 - Q2||_inf`` (any Q1, Q2)."""
    m, pi = ex["m"], ex["pi"]
    g = be.gamma(m)
    lhs = sup(be.bellman(m, ex["Q1"], pi, ex["nu"]) - be.bellman(m, ex["Q2"], pi, ex["nu"]))
    k = g if factor == "gamma" else g * g
    return lhs, k * sup(ex["Q1"] - ex["Q2"])


def gap_contraction_gamma2(ex: Ex, be):
    """Control (false): the same with ``gamma^2``."""
    return gap_contraction(ex, be, factor="gamma2")


def gap_optimality_contraction(ex: Ex, be):
    """Control (true): ``||T* Q1 - T* Q2||_inf <= gamma ||Q1 - Q2||_inf``."""
    m = ex["m"]
    lhs = sup(be.bellman_opt(m, ex["Q1"], ex["nu"]) - be.bellman_opt(m, ex["Q2"], ex["nu"]))
    return lhs, be.gamma(m) * sup(ex["Q1"] - ex["Q2"])


def gap_eq19(ex: Ex, be, horizon: bool = True):
    """eq_19: ``||Q^pi - Q_hat||_inf <= ||T^pi Q_hat - Q_hat||_inf / (1 - gamma)``."""
    m, pi, Qh = ex["m"], ex["pi"], ex["Q_hat"]
    _, Q = be.values(m, pi, ex["nu"])
    res = sup(be.bellman(m, Qh, pi, ex["nu"]) - Qh)
    return sup(Q - Qh), res / (1 - be.gamma(m)) if horizon else res


def gap_eq19_without_horizon(ex: Ex, be):
    """Control (false): eq_19 without its ``1/(1-gamma)``."""
    return gap_eq19(ex, be, horizon=False)


def _residual(ex: Ex, be):
    m, pi, Qh = ex["m"], ex["pi"], ex["Q_hat"]
    return be.bellman(m, Qh, pi, ex["nu"]) - Qh


def gap_eq20(ex: Ex, be):
    """eq_20 squared: ``||T Q_hat - Q_hat||_inf^2 <= C E_{d^{pi_b}}[(T Q_hat - Q_hat)^2]``,
    ``C = max d^pi / d^{pi_b}`` (assumption_1, for the evaluated policy pi)."""
    m = ex["m"]
    res = _residual(ex, be)
    C = be.concentrability(m, ex["pi"], ex["pi_b"])
    d_b = be.occupancy(m, ex["pi_b"])
    return sup(res) ** 2, C * (d_b * res * res).sum()


def gap_eq20_corrected(ex: Ex, be):
    """What assumption_1 gives: ``E_{d^pi}[res^2] <= C E_{d^{pi_b}}[res^2]``."""
    m = ex["m"]
    res = _residual(ex, be)
    C = be.concentrability(m, ex["pi"], ex["pi_b"])
    d, d_b = be.occupancy(m, ex["pi"]), be.occupancy(m, ex["pi_b"])
    return (d * res * res).sum(), C * (d_b * res * res).sum()


def gap_uniform_convergence(ex: Ex, be):
    """lemma_1's uniform-convergence step at ``|D| -> inf``: the bound's right side tends to
    0, so ``lim sup_Q |E(Q) - E_tilde(Q)| <= 0``. With sampled targets (y_hat uses s'_i) the
    limit of ``E_tilde(Q)`` is ``E(Q) + gamma^2 E_{d^{pi_b}}[Var_{s'}(V_Q(s'))]`` (the
    double-sampling bias), here at ``Q = Q^pi`` (in F by the richness assumption)."""
    m, pi = ex["m"], ex["pi"]
    V, _ = be.values(m, pi, ex["nu"])
    d_b = be.occupancy(m, ex["pi_b"])
    g = be.gamma(m)
    gap = g * g * (d_b * be.next_value_var(m, V)).sum()
    return gap, be.zero()


# ----------------------------------------------------------------------------- theorem_1
def gap_pdl(ex: Ex, be, factor: bool = True):
    """thm1 PDL: ``J(pi_safe) - J(pi*) = E_{d^{pi_safe}}[A^{pi*}] / (1 - gamma)``."""
    m, nu = ex["m"], ex["nu"]
    J_s, _, _ = _J(be, m, ex["pi_safe"], nu)
    J_o, V_o, Q_o = _J(be, m, ex["pi_star"], nu)
    d = be.occupancy(m, ex["pi_safe"])
    rhs = (d * (Q_o - V_o[:, None])).sum()
    if factor:
        rhs = rhs / (1 - be.gamma(m))
    return abs(J_s - J_o - rhs), be.zero()


def gap_pdl_missing_factor(ex: Ex, be):
    """Control (false): the PDL with normalised ``d`` and no ``1/(1-gamma)``."""
    return gap_pdl(ex, be, factor=False)


def _split(ex: Ex, be, vkind: str):
    m, nu, Qh = ex["m"], ex["nu"], ex["Q_hat"]
    _, V_o, Q_o = _J(be, m, ex["pi_star"], nu)
    Vh = v_hat(ex, Qh, vkind)
    d = be.occupancy(m, ex["pi_safe"])
    return m, d, Q_o, V_o, Qh, Vh


def gap_advantage_split(ex: Ex, be, vkind: str = "pi", signed: bool = False):
    """thm1 add-and-subtract + triangle: ``E_{d^{pi_safe}} |A^{pi*}| <=
    E_{d^{pi_safe}}[|Q* - Q_hat| + |V* - V_hat|]`` (the term ``Q_hat - V_hat`` dropped)."""
    m, d, Q_o, V_o, Qh, Vh = _split(ex, be, vkind)
    A = Q_o - V_o[:, None]
    lhs = (d * A).sum() if signed else (d * np.abs(A)).sum()
    rhs = (d * (np.abs(Q_o - Qh) + np.abs(V_o - Vh)[:, None])).sum()
    return lhs, rhs


def gap_advantage_split_iql(ex: Ex, be):
    """The same with IQL's ``V_hat`` (expectile of ``Q_hat`` under ``pi_b``)."""
    return gap_advantage_split(ex, be, vkind="iql")


def gap_advantage_split_signed(ex: Ex, be):
    """Condition found: signed, with ``E_{a~pi_safe} Q_hat <= V_hat`` (pi_safe greedy)."""
    return gap_advantage_split(ex, be, vkind="pi", signed=True)


def gap_eq29_first(ex: Ex, be):
    """eq_29, first line: ``|J(pi_safe) - J(pi*)| <= E_{d^{pi_safe}}|A^{pi*}| / (1-gamma)``."""
    m, nu = ex["m"], ex["nu"]
    J_s, _, _ = _J(be, m, ex["pi_safe"], nu)
    J_o, V_o, Q_o = _J(be, m, ex["pi_star"], nu)
    d = be.occupancy(m, ex["pi_safe"])
    return abs(J_s - J_o), (d * np.abs(Q_o - V_o[:, None])).sum() / (1 - be.gamma(m))


def gap_eq29(ex: Ex, be, vkind: str = "pi"):
    """eq_29: ``|J(pi_safe) - J(pi*)| <= (||Q_hat - Q*|| + ||V_hat - V*||) / (1 - gamma)``."""
    m, nu = ex["m"], ex["nu"]
    J_s, _, _ = _J(be, m, ex["pi_safe"], nu)
    J_o, V_o, Q_o = _J(be, m, ex["pi_star"], nu)
    Vh = v_hat(ex, ex["Q_hat"], vkind)
    return abs(J_s - J_o), (sup(ex["Q_hat"] - Q_o) + sup(Vh - V_o)) / (1 - be.gamma(m))


def gap_sup_as_mean(ex: Ex, be):
    """thm1: ``||V_hat - V*||_inf^2 = E_{s~d^{pi_safe}}[(E_{pi*}[Q_hat - Q*])^2]`` (equality)."""
    m, d, Q_o, V_o, Qh, Vh = _split(ex, be, "pi")
    d_s = d.sum(axis=1)
    diff = Vh - V_o
    return abs(sup(diff) ** 2 - (d_s * diff * diff).sum()), be.zero()


def gap_jensen(ex: Ex, be, vkind: str = "pi"):
    """thm1 Jensen: ``|V_hat - V*| <= E_{pi*}|Q_hat - Q*|`` at every s, and
    ``E_{d_s}[(V_hat - V*)^2] <= E_{d_s} E_{pi*}[(Q_hat - Q*)^2]``; returns the worse gap."""
    m, d, Q_o, V_o, Qh, Vh = _split(ex, be, vkind)
    p = ex["pi_star"]
    d_s = d.sum(axis=1)
    X = Qh - Q_o
    point = (np.abs(Vh - V_o) - np.einsum("sa,sa->s", p, np.abs(X))).max()
    sq = (d_s * (Vh - V_o) ** 2).sum() - (d_s * np.einsum("sa,sa->s", p, X * X)).sum()
    return max(point, sq), be.zero()


def gap_jensen_iql(ex: Ex, be):
    """The Jensen step with IQL's ``V_hat``."""
    return gap_jensen(ex, be, vkind="iql")


def gap_closeness(ex: Ex, be, vkind: str = "pi", bias: bool = False):
    """thm1 "pi_safe and pi* close": ``||V_hat - V*||_inf <= ||Q_hat - Q*||_inf``."""
    m, d, Q_o, V_o, Qh, Vh = _split(ex, be, vkind)
    rhs = sup(Qh - Q_o)
    if bias:
        rhs = rhs + sup(v_hat(ex, Q_o, vkind) - V_o)
    return sup(Vh - V_o), rhs


def gap_closeness_iql(ex: Ex, be):
    """The closeness step with IQL's ``V_hat``."""
    return gap_closeness(ex, be, vkind="iql")


def gap_closeness_iql_bias(ex: Ex, be):
    """Condition found: plus the expectile's bias ``||expectile_{pi_b}(Q*) - V*||_inf``."""
    return gap_closeness(ex, be, vkind="iql", bias=True)


def gap_factor2(ex: Ex, be):
    """thm1 last display / thm2: ``|J(pi_safe) - J(pi*)| <= 2 ||Q_hat - Q*||_inf/(1-gamma)``."""
    m, nu = ex["m"], ex["nu"]
    J_s, _, _ = _J(be, m, ex["pi_safe"], nu)
    J_o, _, Q_o = _J(be, m, ex["pi_star"], nu)
    return abs(J_s - J_o), 2 * sup(ex["Q_hat"] - Q_o) / (1 - be.gamma(m))


# ----------------------------------------------------------------------------- theorem_3
@st.composite
def rate_parameters(draw):
    """Positive constants of theorem_1 to theorem_3: c_m, r_m, C_safe, C_perf, d_theta, L,
    rho, gamma, epsilon."""
    f = st.floats
    return {
        "c_m": draw(f(0.01, 100)),
        "r_m": draw(f(0.01, 100)),
        "C_safe": draw(f(1, 1e4)),
        "C_perf": draw(f(1, 1e4)),
        "d_theta": draw(f(2, 1e7)),
        "L": draw(f(1, 100)),
        "rho": draw(f(1e-6, 0.5)),
        "gamma": draw(f(0.0, 0.999)),
        "eps": draw(f(1e-4, 10)),
    }


def theorem_bounds(p: dict[str, float], N: float) -> tuple[float, float]:
    """The right sides of theorem_1 (excess over kappa) and theorem_2, constant 1."""
    cx = np.sqrt(p["d_theta"] * p["L"] * np.log(p["d_theta"]) + np.log(1 / p["rho"]))
    h2 = (1 - p["gamma"]) ** 2 * np.sqrt(N)
    return p["c_m"] * np.sqrt(p["C_safe"]) * cx / h2, p["r_m"] * np.sqrt(p["C_perf"]) * cx / h2


def theorem3_N(p: dict[str, float]) -> float:
    """theorem_3's N with its logarithms kept: ``T^4/eps^2 max{c_m^2 C_safe X, r_m^2 C_perf X}``,
    ``X = d_theta L log d_theta + log(1/rho)``."""
    X = p["d_theta"] * p["L"] * np.log(p["d_theta"]) + np.log(1 / p["rho"])
    T = 1 / (1 - p["gamma"])
    return (
        T**4 / p["eps"] ** 2 * max(p["c_m"] ** 2 * p["C_safe"] * X, p["r_m"] ** 2 * p["C_perf"] * X)
    )


def gap_theorem3_inversion(ex: Ex, be):
    """theorem_3 from theorem_1 and theorem_2: at ``N`` both bounds are ``<= eps`` and one is
    ``= eps``."""
    b1, b2 = theorem_bounds(ex, theorem3_N(ex))
    return abs(max(b1, b2) / ex["eps"] - 1.0), 0.0
