"""The KLBall optimum by its Lagrangian dual: Newton's method on the multipliers, with the
inner problem, a KL-regularised MDP, solved exactly by soft policy iteration.

**The problem** (the package doc's ``KLBall``; ``d`` the normalised occupancy of ``pi``)::

    max_pi  J_f(pi) = <d, f> / (1 - gamma)
    s.t.    KL_occ(pi) = sum_{s,a} d(s,a) log(pi(a|s) / pi_b(a|s)) <= eps_kl,
            J_c_j(pi) <= kappa_j.

**The dual.** With multipliers ``eta >= 0`` (KL) and ``lambda >= 0`` (costs),
``g(eta, lambda) = max_pi [J_{f - lambda.c}(pi) - eta (KL_occ(pi) - eps)] + lambda.kappa``
is convex, ``g >= optimum`` for every ``(eta, lambda)`` (weak duality), and equal to it at
the minimiser (Slater: ``pi_b`` has ``KL_occ = 0``). Units: ``KL_occ = sum_s d_s(s)
KL(pi(.|s) || pi_b(.|s))`` sums the per-state KL over the *normalised* occupancy, while
``J = <d, nu> / (1 - gamma)``, so ``eta KL_occ = (1 / (1 - gamma)) sum_s d_s(s) tau KL_s``:
the inner problem is the MDP with per-step reward ``nu - tau KL(pi(.|s) || pi_b(.|s))``,
``nu = f - lambda.c``, at the **temperature** ``tau = eta (1 - gamma)``. Its optimum solves
the soft Bellman equation with the behaviour prior::

    Q = nu + gamma P V,   V(s) = tau log sum_a pi_b(a|s) exp(Q(s,a) / tau),
    pi(a|s) = pi_b(a|s) exp((Q(s,a) - V(s)) / tau)            (on pi_b's support),

and ``g = d0 @ V + eta eps + lambda @ kappa``. ``eta`` is ``d optimum / d eps_kl`` (the
units of the Clarabel path's ``duals.kl``), ``lambda_j`` is ``d optimum / d kappa_j``, and
``V`` is the flow dual (``duals.value``).

**Soft policy iteration** (the inner solve): evaluate the current policy's regularised
return exactly (one linear solve, :mod:`.linear`: dense LU up to ``DENSE_STATES`` states,
warm-started BiCGSTAB on CSR beyond), then ``pi <- pi_b exp((Q - V) / tau)`` in
log-sum-exp form. It is Newton's method on the soft Bellman equation: a few iterations,
quadratically convergent; it stops when the Bellman residual ``max(T V - V)`` is below
``1e-11 (1 - gamma)`` of the value scale, which bounds ``V* - T V`` by
``gamma * residual / (1 - gamma)``.

**Newton on the dual.** ``dg/deta = eps - KL_occ(pi*)``, ``dg/dlambda_j = kappa_j -
J_c_j(pi*)`` (Danskin), and the Hessian is exact and cheap: with ``A_x = Q_x - V_x`` the
advantage of signal ``x`` under ``pi*`` (``x = log(pi*/pi_b)`` for ``tau``, ``c_j`` for
``lambda_j``; ``d log pi* / d theta_x = -A_x / tau``), ``d^2 (d0 @ V) / d theta_x d theta_y
= sum_{s,a} d(s,a) A_x A_y / (tau (1 - gamma))``, in ``(tau, lambda)``; ``tau = eta (1 -
gamma)`` rescales the ``eta`` row. Projected Newton (costs at ``lambda_j = 0`` with an
outward gradient are held there) with an Armijo line search on ``g``; a step that would
cut ``eta`` by more than 10x is shortened to do so (fraction to the boundary).

**Special cases.** ``eta -> 0`` (the KL budget is slack): once a Newton step wants to cut
``eta`` tenfold, the inner problem is solved at ``eta_floor`` (its KL term below 1e-3 of
the tolerance); if that policy is inside the ball, it is the answer for K = 0 (certified
by the same gap bound), and for K >= 1 the Support(pi_b) LP is solved (HiGHS) and returned
when its optimum lies in the ball (``duals.kl = 0``, ``info["kl_slack"]``). ``eps_kl = 0``
is ``pi = pi_b``. Infeasible thresholds: a dual value below ``min f / (1 - gamma)`` (no
policy can earn less) certifies infeasibility, and the first threshold that cannot be
met, in priority order, is named with its least achievable value (the same dual with
``f = -c_j``), as on the LP path.

**Tolerance.** Stop when, for the recovered policy ``pi*`` evaluated exactly,
``err + |eta (eps - KL_occ)| + sum_j |lambda_j (kappa_j - J_c_j)| <= KL_DUAL_RTOL * max|f| /
(1 - gamma)`` (``err`` the inner solve's bound, so this bounds ``g - J_f(pi*)``: ``J_f(pi*)``
is within it of the optimum), with ``KL_occ(pi*) <= eps (1 + KL_DUAL_KL_RTOL)`` and
``J_c_j(pi*) <= kappa_j + KL_DUAL_RTOL * c_max / (1 - gamma)``; ``KL_DUAL_RTOL = 1e-9``,
``KL_DUAL_KL_RTOL = 1e-7``. ``info`` records the gap bound, ``eta``, ``tau``, the Newton
iterations and the soft policy iterations. A dual that does not converge falls back to
the Clarabel cone program (``tried = ("KL dual", "CLARABEL", ...)``), with a warning.

**Limits.** With large multipliers (a thin feasible slab: a threshold close to the least
value the ball allows, a held lexicographic stage) the dual's rounding floor, ``1e-11`` of
the Lagrangian's scale ``max|f| / (1 - gamma) + sum_j lambda_j c_max / (1 - gamma) + eta
eps``, exceeds ``KL_DUAL_RTOL``: the answer then carries ``optimal_inaccurate`` (and a
warning) with its gap bound in ``info``. Degenerate programs whose multipliers are not
unique, a constant objective on ``pi_b``'s support under a binding cost (a pure feasibility
problem) or a weakly active threshold on a one-dimensional program, can stop the Newton
iteration (a flat dual, or multipliers that grow without bound); it then falls back to the
cone program, which fails on some of these too (tests/test_kl_dual.py keeps them out of
its comparison and says why).
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from scipy.special import logsumexp

from ..cmdp import TabularCMDP
from ..errors import InfeasibleError, SolverError
from ..evaluation import evaluate
from .base import (
    KL_DUAL_KL_RTOL,
    KL_DUAL_RTOL,
    Duals,
    KLBall,
    Solution,
    SolverInaccurateWarning,
    Support,
    check_exact,
    diagnose_infeasible,
    exceeds,
    objective_signal,
    occupancy_kl,
    parse_constraints,
    policy_from_occupancy,
    warn_status,
)
from .linear import transitions
from .program import OccupancyProgram, solve_lp

__all__ = ["KL_DUAL", "KLDual", "solve_kl_dual"]

#: The solver name of this path (``solve_cmdp(..., solver="KL dual")``; the default for a
#: ``KLBall`` without a prebuilt program).
KL_DUAL = "KL dual"
_MAX_NEWTON = 100
_MAX_HALVINGS = 40
_MAX_INNER = 200
_ARMIJO = 1e-4
#: Soft policy iteration stops at a Bellman residual of this times ``(1 - gamma)`` of the
#: value scale, or at one of ``_INNER_STALL`` that stops decreasing (rounding).
_INNER_RTOL = 1e-11
_INNER_STALL = 1e-10
#: The rounding floor of the dual value, relative to the Lagrangian's scale (10x the linear
#: solves' relative residual): it matters only with large multipliers (a thin feasible slab).
_ROUNDING = 1e-11
#: The Lagrangian's scale may grow this much over the start (infeasible thresholds need a
#: few tenfold steps to certify): beyond, the dual is taken to run along a flat, degenerate
#: direction and the cone program takes over.
_RUNAWAY = 1e8


class _NoConvergence(Exception):
    """The dual iteration stopped without meeting its tolerance."""


class _Infeasible(Exception):
    """A dual value certified the thresholds infeasible."""


@dataclass(eq=False)
class _Point:
    """The inner optimum at one ``(eta, lambda)``; the derivatives are filled in later."""

    eta: float
    lam: np.ndarray
    pi: np.ndarray  # (S, A) the soft-optimal policy
    logk: np.ndarray  # (S, A) log(pi / pi_b) on the support, 0 elsewhere
    V: np.ndarray  # (S,) the soft value T V
    g: float  # the dual value (d0 @ V + eta eps + lambda @ kappa)
    err: float  # bound on the optimal soft value's excess over V (J units)
    d: np.ndarray | None = None
    kl: float = np.nan
    J_c: np.ndarray | None = None
    J_f: float = np.nan
    grad: np.ndarray | None = None
    hess: np.ndarray | None = None


class KLDual:
    """The Lagrangian dual of one KLBall program (module doc), built once per model,
    ball, objective and thresholds.

    Args:
        cmdp: the model.  ball: the :class:`~.base.KLBall`.
        maximize: as ``solve_cmdp`` (``"reward"``, a cost index to minimise, an array).
        cons: ``{cost index: kappa}`` (finite thresholds).
    """

    def __init__(self, cmdp: TabularCMDP, ball: KLBall, maximize: Any, cons: dict[int, float]):
        self.cmdp = cmdp
        self.ball = ball
        self.obj = objective_signal(cmdp, maximize)
        self.cons = dict(cons)
        self.idx = list(self.cons)
        self.kappa = np.array([self.cons[j] for j in self.idx], dtype=np.float64)
        self.C = np.asarray(cmdp.c)[self.idx] if self.idx else np.zeros((0, cmdp.S, cmdp.A))
        self.pi_b = ball.behaviour(cmdp)
        self.mask = self.pi_b > 0
        self.log_pib = np.where(self.mask, np.log(np.where(self.mask, self.pi_b, 1.0)), -np.inf)
        self.eps = ball.eps_kl
        g1 = 1.0 - cmdp.gamma
        f = self.obj.f
        #: The value scale ``max(max|f|, r_max, c_max) / (1 - gamma)``.
        self.f_scale = max(float(np.abs(f).max(initial=0.0)), cmdp.r_max, cmdp.c_max, 1e-12) / g1
        self.c_scale = max(cmdp.c_max, 1e-12) / g1
        #: No policy earns less than this (J units): a dual value below it is infeasible.
        self.lower = float(np.min(np.where(self.mask, f, np.inf))) / g1
        kl_max = float(np.max(np.where(self.mask, -self.log_pib, 0.0)))
        self.eta_floor = 1e-3 * KL_DUAL_RTOL * self.f_scale / (self.eps + kl_max + 1e-12)
        self.T = transitions(cmdp)
        self._warm: dict[str, np.ndarray] = {}
        self.inner_iters = 0
        self.newton_iters = 0
        self.resume: _Point | None = None

    # ------------------------------------------------------------------ the inner problem
    def temperature(self, eta: float) -> float:
        """``tau = eta (1 - gamma)``: the per-step KL weight of the multiplier ``eta``
        (module doc: ``KL_occ`` sums over the normalised occupancy, ``J`` over ``d / (1 -
        gamma)``)."""
        return eta * (1.0 - self.cmdp.gamma)

    def _solve(self, system: Any, b: np.ndarray, key: str, transpose: bool = False) -> np.ndarray:
        x = system.solve(b, transpose=transpose, x0=self._warm.get(key))
        self._warm[key] = x
        return x

    def inner(self, eta: float, lam: np.ndarray, start: _Point | None) -> _Point:
        """Soft policy iteration at ``(eta, lambda)`` from ``start``'s policy (or ``pi_b``)."""
        cmdp = self.cmdp
        tau = self.temperature(eta)
        nu = self.obj.f - np.tensordot(lam, self.C, axes=1)
        if start is None:
            pi, logk = self.pi_b, np.zeros_like(self.pi_b)
        else:
            pi, logk = start.pi, start.logk
        tol = _INNER_RTOL * (1.0 - cmdp.gamma) * self.scale(eta, lam)
        res_prev = np.inf
        for _ in range(_MAX_INNER):
            self.inner_iters += 1
            kl_s = np.sum(pi * logk, axis=1)
            system = self.T.system(pi=pi)
            V = self._solve(system, np.sum(pi * nu, axis=1) - tau * kl_s, "V")
            Q = np.where(self.mask, self.T.q(nu, V), -np.inf)
            Q_max = Q.max(axis=1)
            # Logits relative to the best action: exact for ties, no overflow as tau -> 0.
            u = np.where(self.mask, (Q - Q_max[:, None]) / tau, -np.inf)
            lse = logsumexp(u + self.log_pib, axis=1)
            V_new = Q_max + tau * lse
            res = float(np.max(V_new - V))
            logk = np.where(self.mask, u - lse[:, None], 0.0)
            pi = np.where(self.mask, self.pi_b * np.exp(logk), 0.0)
            pi /= pi.sum(axis=1, keepdims=True)
            if res <= tol or (res >= 0.5 * res_prev and res <= _INNER_STALL * tol / _INNER_RTOL):
                break
            res_prev = res
        else:
            raise _NoConvergence(f"soft policy iteration: residual {res:.3g} after {_MAX_INNER}")
        err = cmdp.gamma * max(res, 0.0) / (1.0 - cmdp.gamma)
        g = float(cmdp.d0 @ V_new) + eta * self.eps + float(lam @ self.kappa)
        return _Point(eta=eta, lam=lam, pi=pi, logk=logk, V=V_new, g=g, err=err)

    def derivatives(self, pt: _Point) -> None:
        """Fill in ``pt``'s occupancy, KL, returns, gradient and Hessian (module doc)."""
        cmdp = self.cmdp
        g1 = 1.0 - cmdp.gamma
        tau = self.temperature(pt.eta)
        system = self.T.system(pi=pt.pi)
        d_s = np.clip(self._solve(system, g1 * cmdp.d0, "d", transpose=True), 0.0, None)
        pt.d = d_s[:, None] * pt.pi
        kl_s = np.sum(pt.pi * pt.logk, axis=1)
        pt.kl = float(d_s @ kl_s)
        pt.J_c = np.einsum("sa,ksa->k", pt.d, self.C) / g1
        pt.J_f = float(np.sum(pt.d * self.obj.f)) / g1
        signals = [pt.logk] + list(self.C)
        adv = np.empty((len(signals), cmdp.S, cmdp.A))
        for i, x in enumerate(signals):
            V_x = self._solve(system, np.sum(pt.pi * x, axis=1), f"x{i}")
            adv[i] = np.where(self.mask, self.T.q(x, V_x) - V_x[:, None], 0.0)
        G = np.einsum("isa,jsa,sa->ij", adv, adv, pt.d) / (tau * g1)
        D = np.ones(len(signals))
        D[0] = self.temperature(1.0)  # d tau / d eta
        pt.hess = D[:, None] * G * D[None, :]
        pt.grad = np.concatenate([[self.eps - pt.kl], self.kappa - pt.J_c])

    def scale(self, eta: float, lam: np.ndarray) -> float:
        """The scale of the Lagrangian's terms (J units): ``max|f| / (1 - gamma) + sum_j
        lambda_j c_max / (1 - gamma) + eta eps``; the dual's rounding is relative to it."""
        return self.f_scale + float(np.sum(lam)) * self.c_scale + eta * self.eps

    def gap(self, pt: _Point) -> float:
        """The bound on ``g - J_f(pi)`` of ``pt`` (module doc: the tolerance)."""
        return (
            pt.err
            + abs(pt.eta * (self.eps - pt.kl))
            + float(np.abs(pt.lam) @ np.abs(self.kappa - pt.J_c))
        )

    def gap_tol(self, pt: _Point) -> float:
        """``KL_DUAL_RTOL * max|f| / (1 - gamma)``, plus the rounding floor of the
        Lagrangian's terms, ``_ROUNDING * scale`` (module doc)."""
        return KL_DUAL_RTOL * self.f_scale + _ROUNDING * self.scale(pt.eta, pt.lam)

    def certifies_infeasible(self, pt: _Point) -> bool:
        """Weak duality: every feasible policy earns at most ``g`` and at least ``lower``, so
        ``g`` below ``lower`` (beyond the tolerance and the rounding of ``g``) leaves none."""
        slack = KL_DUAL_RTOL * self.f_scale + _ROUNDING * self.scale(pt.eta, pt.lam)
        return pt.g + pt.err < self.lower - slack

    def converged(self, pt: _Point) -> bool:
        """The module doc's stopping test."""
        return (
            self.gap(pt) <= self.gap_tol(pt)
            and pt.kl <= self.eps * (1.0 + KL_DUAL_KL_RTOL)
            and bool(np.all(pt.J_c <= self.kappa + KL_DUAL_RTOL * self.c_scale))
        )

    # ------------------------------------------------------------------ Newton on the dual
    def _start(self) -> _Point:
        """``lambda = 0``; ``eta`` from ``KL ~ E_d[Var_pi_b(Q)] / (2 tau^2)`` at ``pi_b``."""
        cmdp = self.cmdp
        g1 = 1.0 - cmdp.gamma
        lam = np.zeros(len(self.idx))
        system = self.T.system(pi=self.pi_b)
        V = system.solve(np.sum(self.pi_b * self.obj.f, axis=1))
        d_s = np.clip(system.solve(g1 * cmdp.d0, transpose=True), 0.0, None)
        A = np.where(self.mask, self.T.q(self.obj.f, V) - V[:, None], 0.0)
        var = float(d_s @ np.sum(self.pi_b * A**2, axis=1))
        if var <= (1e-12 * self.f_scale) ** 2 or self.eps == 0:
            eta = self.f_scale
        else:
            eta = np.sqrt(var / (2.0 * self.eps)) / self.temperature(1.0)
        return self.inner(max(eta, 1e3 * self.eta_floor), lam, None)

    def _direction(self, pt: _Point) -> np.ndarray:
        """The projected Newton direction in ``(eta, lambda)``."""
        grad, H = pt.grad, pt.hess
        n = grad.size
        free = np.ones(n, dtype=bool)
        free[1:] = (pt.lam > 0) | (grad[1:] < 0)
        step = np.zeros(n)
        Hf = H[np.ix_(free, free)]
        gf = grad[free]
        ridge = 0.0
        for _ in range(30):
            try:
                L = np.linalg.cholesky(Hf + ridge * np.eye(Hf.shape[0]))
                break
            except np.linalg.LinAlgError:
                ridge = max(2 * ridge, 1e-14 * max(float(np.trace(Hf)), 1e-300))
        else:
            raise _NoConvergence("the dual Hessian is not positive definite")
        # A flat direction (a cost that does not vary, an infeasible threshold) gets at most
        # a tenfold move, so that the dual value can certify infeasibility in a few steps.
        cap = 10.0 * np.concatenate(
            [[max(pt.eta, self.eta_floor)], np.maximum(pt.lam, self.f_scale / self.c_scale)]
        )
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            step[free] = -np.linalg.solve(L.T, np.linalg.solve(L, gf))
        if not np.all(np.isfinite(step)):  # a zero Hessian: the dual is linear there
            step[free] = -np.sign(gf) * cap[free]
        over = float(np.max(np.abs(step) / cap))
        return step / over if over > 1.0 else step

    def _trial(self, pt: _Point, step: np.ndarray, t: float) -> tuple[float, np.ndarray]:
        eta = pt.eta + t * step[0]
        return max(eta, self.eta_floor), np.clip(pt.lam + t * step[1:], 0.0, None)

    def _line_search(self, pt: _Point, step: np.ndarray) -> _Point | None:
        t = 1.0
        if step[0] < -0.9 * pt.eta:  # fraction to the boundary: at most a tenfold cut
            t = 0.9 * pt.eta / -step[0]
        noise = 1e-14 * max(abs(pt.g), self.f_scale)
        for _ in range(_MAX_HALVINGS):
            eta, lam = self._trial(pt, step, t)
            new = self.inner(eta, lam, pt)
            moved = np.concatenate([[eta - pt.eta], lam - pt.lam])
            if new.g <= pt.g + _ARMIJO * float(pt.grad @ moved) + noise:
                return new
            t *= 0.5
        return None

    def _slack(self, pt: _Point) -> _Point | None:
        """The inner optimum at ``eta_floor`` if it lies in the ball (module doc)."""
        low = self.inner(self.eta_floor, pt.lam, pt)
        self.derivatives(low)
        return low if low.kl <= self.eps else None

    def run(self, resume: _Point | None = None) -> tuple[_Point | None, bool]:
        """Newton's method; ``(point, kl_slack)`` (``point`` None when the KL budget looks
        slack with cost constraints: the Support LP decides, and ``run(self.resume)`` goes
        on without that test). Raises ``_Infeasible`` or ``_NoConvergence``."""
        if resume is None:
            pt = self._start()
            self.derivatives(pt)
        else:
            pt = resume
        slack_tested = resume is not None
        start_scale = self.scale(pt.eta, pt.lam)
        stuck = 0  # steps with a closed gap but an infeasible policy (a degenerate dual)
        flat = 0  # steps that did not lower the dual value
        for it in range(1, _MAX_NEWTON + 1):
            self.newton_iters = it
            if self.converged(pt):
                return pt, False
            stuck = stuck + 1 if self.gap(pt) <= self.gap_tol(pt) else 0
            if stuck > 3:
                raise _NoConvergence(
                    f"the gap closed at eta = {pt.eta:.3g}, lambda = {pt.lam} but the policy "
                    f"misses the ball or a threshold (KL {pt.kl:.6g}, J_c {pt.J_c})"
                )
            if self.certifies_infeasible(pt):
                raise _Infeasible
            if self.scale(pt.eta, pt.lam) > _RUNAWAY * start_scale:
                raise _NoConvergence(f"the multipliers ran away (eta {pt.eta:.3g}, {pt.lam})")
            step = self._direction(pt)
            if step[0] < -0.9 * pt.eta and not slack_tested:
                slack_tested = True
                low = self._slack(pt)
                if low is not None and (not self.idx or self.converged(low)):
                    return low, True
                if low is not None:
                    self.resume = pt
                    return None, True
            if self.idx and pt.eta <= 10 * self.eta_floor and resume is None:
                # eta -> 0 with cost constraints: the ball is slack, the Support LP decides
                self.resume = pt
                return None, True
            new = self._line_search(pt, step)
            if new is None:
                raise _NoConvergence(
                    f"line search failed at eta = {pt.eta:.6g}, gap bound {self.gap(pt):.3g}"
                )
            self.derivatives(new)
            flat = flat + 1 if new.g >= pt.g - 1e-14 * max(abs(pt.g), self.f_scale) else 0
            if flat > 3:
                raise _NoConvergence(f"no progress at eta = {new.eta:.3g}, lambda = {new.lam}")
            pt = new
        if self.certifies_infeasible(pt):
            raise _Infeasible
        raise _NoConvergence(f"{_MAX_NEWTON} Newton steps, gap bound {self.gap(pt):.3g}")

    # ------------------------------------------------------------------ the answer
    def solution(self, pt: _Point, t0: float, kl_slack: bool) -> Solution:
        """The :class:`~.base.Solution` of a converged point, evaluated exactly."""
        cmdp = self.cmdp
        pi = policy_from_occupancy(pt.d, self.mask, self.pi_b)
        ev = evaluate(cmdp, pi)
        lam_full = np.zeros(cmdp.K)
        lam_full[self.idx] = pt.lam
        eta = 0.0 if kl_slack else pt.eta
        sol = Solution(
            policy=ev.policy,
            occupancy=ev.occupancy,
            J_r=ev.J_r,
            J_c=ev.J_c,
            objective=self.obj.sign * pt.J_f + 0.0,
            duals=Duals(cost=lam_full, value=pt.V.copy(), kl=eta),
            status="optimal"
            if self.gap(pt) <= KL_DUAL_RTOL * self.f_scale
            else "optimal_inaccurate",
            solver=KL_DUAL,
            solve_time=time.perf_counter() - t0,
            tried=(KL_DUAL,),
            info={
                "eta": pt.eta,
                "temperature": self.temperature(pt.eta),
                "gap": self.gap(pt),
                "dual_value": pt.g + pt.err,
                "kl": pt.kl,
                "kl_slack": kl_slack,
                "newton": self.newton_iters,
                "soft_policy_iterations": self.inner_iters,
            },
        )
        warn_status(sol)
        check_exact(sol, self.obj.label, max(cmdp.r_max, cmdp.c_max, 1e-12))
        return sol


def _behaviour_solution(dual: KLDual, t0: float) -> Solution:
    """``eps_kl = 0``: the ball is ``pi = pi_b`` on visited states (``duals.kl = inf``)."""
    cmdp = dual.cmdp
    ev = evaluate(cmdp, dual.pi_b)
    J_c = ev.J_c[dual.idx]

    def least_given(j: int, held: list[int]) -> float:
        return float(ev.J_c[j])

    if np.any([exceeds(v, k) for v, k in zip(J_c, dual.kappa, strict=True)]):
        diagnose_infeasible(least_given, dual.cons, " under the restriction KLBall (eps_kl = 0)")
    value = dual.T.system(pi=dual.pi_b).solve(np.sum(dual.pi_b * dual.obj.f, axis=1))
    J_f = float(np.sum(ev.occupancy * dual.obj.f)) / (1.0 - cmdp.gamma)
    return Solution(
        policy=ev.policy,
        occupancy=ev.occupancy,
        J_r=ev.J_r,
        J_c=ev.J_c,
        objective=dual.obj.sign * J_f,
        duals=Duals(cost=np.zeros(cmdp.K), value=value, kl=float("inf")),
        status="optimal",
        solver=KL_DUAL,
        solve_time=time.perf_counter() - t0,
        tried=(KL_DUAL,),
        info={"kl_slack": False, "eta": float("inf")},
    )


def solve_kl_dual(
    cmdp: TabularCMDP,
    restrict: KLBall,
    *,
    maximize: Any = "reward",
    constraints: Any = None,
) -> Solution:
    """The KLBall optimum by its Lagrangian dual (module doc: formulation, units, tolerance).

    ``solve_cmdp(..., restrict=KLBall(...))`` without a ``solver`` or ``program`` comes
    here. Returns a :class:`~.base.Solution` with ``solver = "KL dual"`` (or the Clarabel
    fallback's). Raises ``InfeasibleError`` naming the first threshold that the ball
    cannot meet and its least achievable value, or ``SolverError``.
    """
    if not isinstance(restrict, KLBall):
        raise TypeError(f"restrict: the KL dual needs a KLBall, got {type(restrict)}")
    cons = parse_constraints(cmdp, constraints)
    t0 = time.perf_counter()
    dual = KLDual(cmdp, restrict, maximize, cons)
    if dual.eps == 0.0:
        return _behaviour_solution(dual, t0)
    try:
        pt, kl_slack = dual.run()
        if pt is not None:
            return dual.solution(pt, t0, kl_slack)
        # The KL budget looks slack with cost constraints: the Support(pi_b) LP decides.
        try:
            sol = solve_lp(
                OccupancyProgram(cmdp, Support(pi_b=dual.pi_b), warm_start=False), maximize, cons
            )
        except InfeasibleError:  # then so is the ball: its own least values name the threshold
            _diagnose(cmdp, restrict, cons)
            raise
        kl = occupancy_kl(sol.occupancy, dual.pi_b)
        if kl <= dual.eps * (1.0 + KL_DUAL_KL_RTOL):
            return replace(
                sol,
                duals=replace(sol.duals, kl=0.0),
                solver=KL_DUAL,
                tried=(KL_DUAL,) + sol.tried,
                info={"kl_slack": True, "kl": kl, "eta": 0.0, "support_lp": sol.solver},
            )
        # A degenerate LP optimum whose vertex leaves the ball: the dual goes on.
        pt, _ = dual.run(dual.resume)
        return dual.solution(pt, t0, False)
    except _Infeasible:
        _diagnose(cmdp, restrict, cons)
        raise SolverError(
            "the KL dual certified the thresholds infeasible, but each is feasible in "
            "priority order",
            solver=KL_DUAL,
        ) from None
    except _NoConvergence as exc:
        return _fallback(cmdp, restrict, maximize, cons, str(exc))


def _diagnose(cmdp: TabularCMDP, ball: KLBall, cons: dict[int, float]) -> None:
    """Raise ``InfeasibleError`` for the first threshold the ball cannot meet."""

    def least_given(j: int, held: list[int]) -> float | None:
        try:
            return solve_kl_dual(cmdp, ball, maximize=j, constraints={i: cons[i] for i in held})
        except InfeasibleError:
            return None

    def least_value(j: int, held: list[int]) -> float | None:
        sol = least_given(j, held)
        return None if sol is None else float(sol.objective)

    diagnose_infeasible(least_value, cons, " under the restriction KLBall")


def _fallback(
    cmdp: TabularCMDP, ball: KLBall, maximize: Any, cons: dict[int, float], why: str
) -> Solution:
    """The Clarabel cone program, after a dual that did not converge (warned)."""
    warnings.warn(
        f"KL dual: {why}; solving the cone program (Clarabel) instead",
        SolverInaccurateWarning,
        stacklevel=3,
    )
    try:
        sol = solve_lp(
            OccupancyProgram(cmdp, ball, warm_start=False), maximize, cons, solver="CLARABEL"
        )
    except SolverError as exc:
        raise SolverError(
            f"KL dual ({why}) and the cone program failed ({exc})",
            solver="CLARABEL",
            tried=(KL_DUAL,) + exc.tried,
        ) from exc
    return replace(sol, tried=(KL_DUAL,) + sol.tried)
