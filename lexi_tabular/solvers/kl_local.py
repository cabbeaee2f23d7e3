"""The paper's dataset-weighted KL restriction (eq_2, ``definition_1``), solved locally.

Not convex in occupancy space (the package doc says why), so this is a local search over
the policy table, for small models only; :class:`~.base.KLBall` is the convex,
occupancy-weighted ball that the exact programs solve.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import scipy.sparse as sp
from scipy.optimize import minimize

from ..cmdp import TabularCMDP
from ..errors import InfeasibleError, SolverError
from ..evaluation import check_policy, evaluate, occupancy
from .base import Duals, KLBall, Solution, parse_constraints
from .constrained import solve_cmdp

__all__ = ["solve_kl_dataset_weighted"]


def solve_kl_dataset_weighted(
    cmdp: TabularCMDP,
    pi_b: Any,
    eps_kl: float,
    *,
    state_weights: Any = None,
    constraints: Any = None,
    starts: int = 4,
    rng: Any = 0,
    maxiter: int = 300,
) -> Solution:
    """The paper's eq_2 / definition_1 KL version, solved **locally** (small models only).

    ``max_pi J_r(pi)`` s.t. ``J_c_j(pi) <= kappa_j`` and
    ``sum_s D(s) KL(pi(.|s) || pi_b(.|s)) <= eps_kl`` with fixed dataset state weights
    ``D`` (default ``d^{pi_b}``, the infinite-data limit). Not convex in occupancy space
    (package doc), so this is SLSQP over the policy table with exact values and exact
    policy gradients (``dJ/dpi(a|s) = d_s(s) Q(s, a) / (1 - gamma)``), from ``pi_b``, from
    the KLBall optimum and from ``starts - 2`` random perturbations of ``pi_b``; the best
    feasible end point is returned, with ``status = "local_optimum"`` and
    ``solver = "SLSQP (local)"``. A lower bound on the true maximum, not a certificate.
    """
    pi_b = check_policy(cmdp, pi_b, "pi_b")
    eps = float(eps_kl)
    if not np.isfinite(eps) or eps < 0:
        raise ValueError(f"eps_kl = {eps_kl!r}: must be finite and >= 0")
    S, A, K = cmdp.S, cmdp.A, cmdp.K
    if S * A > 400:
        raise ValueError(
            f"solve_kl_dataset_weighted: S*A = {S * A} too large (local, dense; at most 400)"
        )
    w = (
        occupancy(cmdp, pi_b).sum(axis=1)
        if state_weights is None
        else np.asarray(state_weights, dtype=np.float64)
    )
    cons = parse_constraints(cmdp, constraints)
    mask = pi_b > 0
    idx = np.flatnonzero(mask.reshape(-1))
    gen = np.random.default_rng(rng)

    def unpack(z):
        pi = np.zeros(S * A)
        pi[idx] = np.clip(z, 0.0, None)
        pi = pi.reshape(S, A)
        return pi / np.maximum(pi.sum(axis=1, keepdims=True), 1e-300)

    def grad(ev, Q, z):
        g = (ev.state_occupancy[:, None] * Q / (1 - cmdp.gamma)).reshape(-1)[idx]
        return g

    def J(z, which):
        pi = unpack(z)
        ev = evaluate(cmdp, pi)
        if which == "r":
            return ev.J_r, grad(ev, ev.Q_r, z)
        return ev.J_c[which], grad(ev, ev.Q_c[which], z)

    pib_f = pi_b.reshape(-1)[idx]
    w_f = w[idx // A]

    def kl(z):
        zz = np.clip(z, 1e-300, None)
        return float(np.sum(w_f * zz * np.log(zz / pib_f)))

    def kl_grad(z):
        zz = np.clip(z, 1e-300, None)
        return w_f * (np.log(zz / pib_f) + 1.0)

    G = sp.csr_matrix((np.ones(idx.size), (idx // A, np.arange(idx.size))), shape=(S, idx.size))
    nl = [
        {"type": "ineq", "fun": lambda z: eps - kl(z), "jac": lambda z: -kl_grad(z)},
        {"type": "eq", "fun": lambda z: G @ z - 1.0, "jac": lambda z: G.toarray()},
    ]
    for j, k in cons.items():
        nl.append(
            {
                "type": "ineq",
                "fun": lambda z, j=j, k=k: k - J(z, j)[0],
                "jac": lambda z, j=j: -J(z, j)[1],
            }
        )
    x0s = [pib_f.copy()]
    try:
        kb = solve_cmdp(cmdp, constraints=cons, restrict=KLBall(pi_b, eps))
        x0s.append(kb.policy.reshape(-1)[idx])
    except (InfeasibleError, SolverError):
        pass
    for _ in range(max(starts - len(x0s), 0)):
        noise = pib_f * np.exp(0.3 * gen.standard_normal(idx.size))
        x0s.append(noise / (G.T @ (G @ noise)))
    best = None
    t0 = time.perf_counter()
    for x0 in x0s:
        res = minimize(
            lambda z: -J(z, "r")[0],
            x0,
            jac=lambda z: -J(z, "r")[1],
            method="SLSQP",
            bounds=[(1e-12, 1.0)] * idx.size,
            constraints=nl,
            options={"maxiter": maxiter, "ftol": 1e-12},
        )
        pi = unpack(res.x)
        ev = evaluate(cmdp, pi)
        kl_val = float(
            np.sum(
                w[:, None]
                * np.where(
                    mask,
                    pi
                    * np.log(
                        np.where(mask, np.clip(pi, 1e-300, None), 1.0) / np.where(mask, pi_b, 1.0)
                    ),
                    0.0,
                )
            )
        )
        feas = kl_val <= eps + 1e-7 and all(ev.J_c[j] <= k + 1e-7 for j, k in cons.items())
        if feas and (best is None or ev.J_r > best[0].J_r):
            best = (ev, kl_val)
    dt = time.perf_counter() - t0
    if best is None:
        raise SolverError(
            "solve_kl_dataset_weighted: no start reached a feasible point",
            solver="SLSQP (local)",
            status="infeasible",
            tried=("SLSQP",),
        )
    ev, _ = best
    duals = Duals(cost=np.full(K, np.nan), value=np.full(S, np.nan))
    return Solution(
        policy=ev.policy,
        occupancy=ev.occupancy,
        J_r=ev.J_r,
        J_c=ev.J_c,
        objective=ev.J_r,
        duals=duals,
        status="local_optimum",
        solver="SLSQP (local)",
        solve_time=dt,
        tried=("SLSQP",),
    )
