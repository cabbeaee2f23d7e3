"""Exact policy evaluation, Bellman operators, planning and concentrability.

Every routine accepts dense and sparse ``P`` alike and never densifies a sparse one (a
dense ``(S, A, S)`` array at ``S = 10^4, A = 10`` would take 8 GB). Dense models use one LU
factorisation per policy; sparse models use GMRES (relative residual ``rtol``, default
1e-12) with a sparse LU as the fallback when GMRES does not converge (slowly mixing chains
such as long corridors).

Units: ``V``, ``Q`` and ``J`` are unnormalised discounted sums, ``J = d0 @ V =
<d, nu> / (1 - gamma)``; the occupancy ``d`` is normalised (sums to 1).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph
import scipy.sparse.linalg as spla

from .cmdp import TabularCMDP
from .errors import InvalidCMDPError, InvalidPolicyError

__all__ = [
    "PolicyValues",
    "check_policy",
    "policy_transition",
    "policy_average",
    "evaluate",
    "evaluate_nu",
    "signal_array",
    "occupancy",
    "q_from_v",
    "bellman_operator",
    "bellman_optimality_operator",
    "advantage",
    "greedy_policy",
    "value_iteration",
    "policy_iteration",
    "reachable_states",
    "occupancy_support",
    "concentrability",
    "uniform_policy",
    "POLICY_TOL",
]

#: Tolerance on row sums of a policy table.
POLICY_TOL = 1e-8
#: Default relative residual of the Krylov solves on sparse models.
KRYLOV_RTOL = 1e-12


@dataclass(frozen=True, eq=False)
class PolicyValues:
    """Exact values of one policy: what ``evaluate`` returns.

    Attributes:
        policy: the evaluated policy ``(S, A)``.
        V_r: reward value ``(S,)``.  Q_r: reward Q ``(S, A)``.
        V_c: cost values ``(K, S)``.  Q_c: cost Q ``(K, S, A)``.
        state_occupancy: normalised discounted state occupancy ``(S,)``.
        occupancy: normalised discounted occupancy ``d^pi (S, A)``, sums to 1.
        J_r: ``d0 @ V_r``.  J_c: ``d0 @ V_c[j]`` for each cost ``(K,)``.
    """

    policy: np.ndarray
    V_r: np.ndarray
    Q_r: np.ndarray
    V_c: np.ndarray
    Q_c: np.ndarray
    state_occupancy: np.ndarray
    occupancy: np.ndarray
    J_r: float
    J_c: np.ndarray


def uniform_policy(cmdp_or_S: TabularCMDP | int, A: int | None = None) -> np.ndarray:
    """The uniform policy ``(S, A)``, from a model or from ``(S, A)``."""
    if isinstance(cmdp_or_S, TabularCMDP):
        S, A = cmdp_or_S.S, cmdp_or_S.A
    else:
        S = int(cmdp_or_S)
    return np.full((S, A), 1.0 / A)


def check_policy(cmdp: TabularCMDP, pi: Any, name: str = "pi") -> np.ndarray:
    """Return ``pi`` as a float64 ``(S, A)`` array, or raise ``InvalidPolicyError``
    (``InvalidCMDPError`` if ``cmdp`` is not a ``TabularCMDP``)."""
    if not isinstance(cmdp, TabularCMDP):
        raise InvalidCMDPError(
            f"cmdp: expected a TabularCMDP, got {type(cmdp).__name__} (build one with "
            "TabularCMDP(P=..., r=..., c=..., gamma=..., d0=...))"
        )
    if pi is None:
        raise InvalidPolicyError(f"{name}: missing (got None)")
    if getattr(getattr(pi, "dtype", None), "kind", None) == "c":
        raise InvalidPolicyError(f"{name}: complex values are not allowed")
    try:
        pi = np.asarray(pi, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidPolicyError(f"{name}: cannot be converted to a float array ({exc})") from exc
    if pi.shape != (cmdp.S, cmdp.A):
        raise InvalidPolicyError(
            f"{name}: expected shape (S, A) = ({cmdp.S}, {cmdp.A}), got {pi.shape}"
        )
    if not np.isfinite(pi).all():
        s, a = np.argwhere(~np.isfinite(pi))[0]
        raise InvalidPolicyError(f"{name}[{s}, {a}] = {pi[s, a]}: not finite")
    if (pi < 0).any():
        s, a = np.argwhere(pi < 0)[0]
        raise InvalidPolicyError(f"{name}[{s}, {a}] = {pi[s, a]!r}: probabilities must be >= 0")
    sums = pi.sum(axis=1)
    bad = np.abs(sums - 1.0) > POLICY_TOL
    if bad.any():
        s = int(np.argmax(bad))
        raise InvalidPolicyError(
            f"{name}[{s}, :] sums to {sums[s]!r}, not 1 (tolerance {POLICY_TOL})"
        )
    return pi


def signal_array(cmdp: TabularCMDP, nu: Any) -> np.ndarray:
    """The signal ``nu (S, A)``: ``None`` (or ``"reward"``) is the reward, an int is that
    cost, else an ``(S, A)`` array."""
    if nu is None or (isinstance(nu, str) and nu == "reward"):
        return cmdp.r
    if isinstance(nu, (int, np.integer)):
        if not 0 <= int(nu) < cmdp.K:
            raise ValueError(f"nu: cost index {nu} out of range for K = {cmdp.K}")
        return cmdp.c[int(nu)]
    arr = np.asarray(nu, dtype=np.float64)
    if arr.shape != (cmdp.S, cmdp.A):
        raise ValueError(f"nu: expected shape ({cmdp.S}, {cmdp.A}), got {arr.shape}")
    return arr


def policy_transition(cmdp: TabularCMDP, pi: np.ndarray):
    """``P_pi (S, S)``, ``P_pi[s, t] = sum_a pi(a|s) P(t|s, a)``; CSR for a sparse model."""
    pi = check_policy(cmdp, pi)
    if cmdp.is_sparse:
        S, A = cmdp.S, cmdp.A
        rows = np.repeat(np.arange(S), A)
        cols = np.arange(S * A)
        Pi = sp.csr_matrix((pi.reshape(-1), (rows, cols)), shape=(S, S * A))
        return (Pi @ cmdp.P).tocsr()
    return np.einsum("sa,sat->st", pi, cmdp.P)


def policy_average(pi: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``sum_a pi(a|s) x(..., s, a)`` over the last axis: ``(..., S)``."""
    return np.einsum("sa,...sa->...s", pi, x)


class _Resolvent:
    """Solves ``(I - gamma P_pi) x = b`` and ``(I - gamma P_pi)^T x = b`` for many ``b``."""

    def __init__(self, gamma: float, P_pi, rtol: float = KRYLOV_RTOL):
        self.S = P_pi.shape[0]
        self.rtol = rtol
        if sp.issparse(P_pi):
            eye = sp.identity(self.S, format="csr")
            self.M = (eye - gamma * P_pi).tocsr()
            self.MT = self.M.T.tocsr()
            self._splu = None
            self.lu = None
        else:
            self.M = np.eye(self.S) - gamma * P_pi
            self.lu = sla.lu_factor(self.M, check_finite=False)

    def _krylov(self, M, b: np.ndarray, transpose: bool) -> np.ndarray:
        if not np.any(b):
            return np.zeros_like(b)
        x, info = spla.gmres(M, b, rtol=self.rtol, atol=0.0, restart=60, maxiter=100)
        if info == 0:
            return x
        # Slowly mixing chain: fall back to a direct sparse factorisation.
        if self._splu is None:
            self._splu = spla.splu(self.M.tocsc())
        return self._splu.solve(b, trans="T" if transpose else "N")

    def solve(self, b: np.ndarray, transpose: bool = False) -> np.ndarray:
        b = np.asarray(b, dtype=np.float64)
        if self.lu is not None:
            return sla.lu_solve(self.lu, b, trans=1 if transpose else 0, check_finite=False)
        M = self.MT if transpose else self.M
        if b.ndim == 1:
            return self._krylov(M, b, transpose)
        return np.column_stack([self._krylov(M, b[:, k], transpose) for k in range(b.shape[1])])


def q_from_v(cmdp: TabularCMDP, nu: Any, V: np.ndarray) -> np.ndarray:
    """``Q = nu + gamma P V`` for ``V (S,)`` -> ``(S, A)``, or ``V (m, S)`` -> ``(m, S, A)``."""
    nu_arr = nu if isinstance(nu, np.ndarray) and nu.ndim == 3 else signal_array(cmdp, nu)
    V = np.asarray(V, dtype=np.float64)
    S, A = cmdp.S, cmdp.A
    if V.ndim == 1:
        PV = np.asarray(cmdp.P_flat @ V).reshape(S, A)
    else:
        PV = np.asarray(cmdp.P_flat @ V.T).T.reshape(V.shape[0], S, A)
    return nu_arr + cmdp.gamma * PV


def evaluate(cmdp: TabularCMDP, pi: Any, *, rtol: float = KRYLOV_RTOL) -> PolicyValues:
    """Exact values of ``pi`` for the reward and every cost, and its occupancy.

    One factorisation (dense) or one Krylov solve per right-hand side (sparse) of
    ``(I - gamma P_pi) V = nu_pi`` for ``nu`` in ``(r, c_0, ..., c_{K-1})``, and of
    ``(I - gamma P_pi)^T d_s = (1 - gamma) d0`` for the state occupancy.
    """
    pi = check_policy(cmdp, pi)
    P_pi = policy_transition(cmdp, pi)
    res = _Resolvent(cmdp.gamma, P_pi, rtol=rtol)
    signals = np.concatenate([cmdp.r[None], cmdp.c], axis=0)  # (K+1, S, A)
    rhs = policy_average(pi, signals).T  # (S, K+1)
    V = res.solve(rhs).T  # (K+1, S)
    d_s = res.solve((1.0 - cmdp.gamma) * cmdp.d0, transpose=True)
    d_s = np.clip(d_s, 0.0, None)
    d = d_s[:, None] * pi
    Q = q_from_v(cmdp, signals, V)  # (K+1, S, A)
    J = V @ cmdp.d0
    out = PolicyValues(
        policy=pi.copy(),
        V_r=V[0],
        Q_r=Q[0],
        V_c=V[1:],
        Q_c=Q[1:],
        state_occupancy=d_s,
        occupancy=d,
        J_r=float(J[0]),
        J_c=J[1:].copy(),
    )
    for arr in (
        out.policy,
        out.V_r,
        out.Q_r,
        out.V_c,
        out.Q_c,
        out.state_occupancy,
        out.occupancy,
        out.J_c,
    ):
        arr.setflags(write=False)
    return out


def evaluate_nu(cmdp: TabularCMDP, pi: Any, nu: Any = None) -> tuple[np.ndarray, np.ndarray]:
    """``(V, Q)`` of ``pi`` for one signal ``nu`` (reward, a cost index, or an ``(S, A)`` array)."""
    pi = check_policy(cmdp, pi)
    nu_arr = signal_array(cmdp, nu)
    res = _Resolvent(cmdp.gamma, policy_transition(cmdp, pi))
    V = res.solve(policy_average(pi, nu_arr))
    return V, q_from_v(cmdp, nu_arr, V)


def occupancy(cmdp: TabularCMDP, pi: Any) -> np.ndarray:
    """The normalised discounted occupancy ``d^pi (S, A)`` (sums to 1)."""
    pi = check_policy(cmdp, pi)
    res = _Resolvent(cmdp.gamma, policy_transition(cmdp, pi))
    d_s = np.clip(res.solve((1.0 - cmdp.gamma) * cmdp.d0, transpose=True), 0.0, None)
    return d_s[:, None] * pi


def bellman_operator(cmdp: TabularCMDP, Q: np.ndarray, pi: Any, nu: Any = None) -> np.ndarray:
    """``(T^pi_nu Q)(s, a) = nu(s, a) + gamma E_{s'~P} E_{a'~pi}[Q(s', a')]`` (definition_2)."""
    pi = check_policy(cmdp, pi)
    return q_from_v(
        cmdp, signal_array(cmdp, nu), policy_average(pi, np.asarray(Q, dtype=np.float64))
    )


def bellman_optimality_operator(
    cmdp: TabularCMDP,
    Q: np.ndarray,
    nu: Any = None,
    *,
    maximize: bool = True,
    mask: np.ndarray | None = None,
) -> np.ndarray:
    """``(T* Q)(s, a) = nu + gamma E_{s'}[max_{a'} Q(s', a')]`` (``min`` if not ``maximize``).

    ``mask (S, A)``, if given, restricts the ``max`` to allowed actions (support constraints).
    """
    Q = np.asarray(Q, dtype=np.float64)
    if mask is not None:
        Q = np.where(mask, Q, -np.inf if maximize else np.inf)
    V = Q.max(axis=1) if maximize else Q.min(axis=1)
    return q_from_v(cmdp, signal_array(cmdp, nu), V)


def advantage(Q: np.ndarray, pi: np.ndarray) -> np.ndarray:
    """``A(s, a) = Q(s, a) - sum_a' pi(a'|s) Q(s, a')``."""
    Q = np.asarray(Q, dtype=np.float64)
    return Q - policy_average(pi, Q)[..., None]


def greedy_policy(
    Q: np.ndarray, *, maximize: bool = True, mask: np.ndarray | None = None, atol: float = 0.0
) -> np.ndarray:
    """A deterministic greedy policy ``(S, A)``; ties go to the lowest action index.

    ``mask (S, A)`` restricts the choice to allowed actions (every row needs one).
    ``atol`` treats actions within ``atol`` of the best as ties.
    """
    Q = np.asarray(Q, dtype=np.float64)
    score = Q if maximize else -Q
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if not mask.any(axis=1).all():
            s = int(np.argmin(mask.any(axis=1)))
            raise ValueError(f"mask: state {s} allows no action")
        score = np.where(mask, score, -np.inf)
    best = score.max(axis=1, keepdims=True)
    a = np.argmax(score >= best - atol, axis=1)
    pi = np.zeros_like(Q)
    pi[np.arange(Q.shape[0]), a] = 1.0
    return pi


def value_iteration(
    cmdp: TabularCMDP,
    nu: Any = None,
    *,
    maximize: bool = True,
    tol: float = 1e-10,
    max_iter: int | None = None,
    mask: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Optimal ``Q*`` by value iteration and a greedy policy: ``(Q, pi)``.

    Stops when ``||Q_{k+1} - Q_k||_inf <= tol (1 - gamma) / gamma``, which bounds the error
    of ``Q`` by ``tol``. ``mask`` restricts actions (support-restricted optimum).
    """
    nu_arr = signal_array(cmdp, nu)
    g = cmdp.gamma
    if max_iter is None:
        span = float(np.ptp(nu_arr)) + 1.0
        max_iter = int(np.ceil(np.log(tol * (1 - g) / span) / np.log(max(g, 1e-12)))) + 100
        max_iter = max(max_iter, 10)
    Q = np.zeros((cmdp.S, cmdp.A))
    stop = tol * (1 - g) / max(g, 1e-300)
    for _ in range(max_iter):
        Q_new = bellman_optimality_operator(cmdp, Q, nu_arr, maximize=maximize, mask=mask)
        if np.max(np.abs(Q_new - Q)) <= stop:
            Q = Q_new
            break
        Q = Q_new
    else:
        warnings.warn(
            f"value_iteration: not converged to {tol} in {max_iter} iterations",
            RuntimeWarning,
            stacklevel=2,
        )
    return Q, greedy_policy(Q, maximize=maximize, mask=mask)


def policy_iteration(
    cmdp: TabularCMDP,
    nu: Any = None,
    *,
    maximize: bool = True,
    pi0: np.ndarray | None = None,
    max_iter: int = 1000,
    mask: np.ndarray | None = None,
    tol: float = 1e-12,
) -> tuple[np.ndarray, np.ndarray]:
    """Howard's policy iteration: an optimal deterministic policy and its ``V``: ``(pi, V)``.

    A switch is made only where it improves by more than ``tol`` (relative to the value
    scale), so the loop terminates despite rounding. ``mask`` restricts actions.
    """
    nu_arr = signal_array(cmdp, nu)
    if pi0 is None:
        pi = greedy_policy(nu_arr, maximize=maximize, mask=mask)
    else:
        pi = check_policy(cmdp, pi0, "pi0")
    sign = 1.0 if maximize else -1.0
    scale = (float(np.abs(nu_arr).max()) + 1e-300) / (1 - cmdp.gamma)
    for _ in range(max_iter):
        V, Q = evaluate_nu(cmdp, pi, nu_arr)
        score = sign * Q
        if mask is not None:
            score = np.where(mask, score, -np.inf)
        current = sign * V
        best_a = np.argmax(score, axis=1)
        best = score[np.arange(cmdp.S), best_a]
        improve = best > current + tol * scale
        if not improve.any():
            return pi, V
        pi = pi.copy()
        pi[improve] = 0.0
        pi[np.flatnonzero(improve), best_a[improve]] = 1.0
    warnings.warn(
        f"policy_iteration: no convergence in {max_iter} iterations", RuntimeWarning, stacklevel=2
    )
    return pi, V


def reachable_states(cmdp: TabularCMDP, pi: Any) -> np.ndarray:
    """Boolean ``(S,)``: states with positive occupancy under ``pi`` (structural, exact).

    A state is reachable if some path from ``supp(d0)`` has positive probability under
    ``pi``. With ``gamma = 0`` only ``supp(d0)`` has occupancy.
    """
    pi = check_policy(cmdp, pi)
    start = cmdp.d0 > 0
    if cmdp.gamma == 0.0:
        return start.copy()
    P_pi = policy_transition(cmdp, pi)
    G = sp.csr_matrix(P_pi) if not sp.issparse(P_pi) else P_pi
    G = (G > 0).astype(np.int8)
    S = cmdp.S
    # A virtual source S with edges to supp(d0).
    src = sp.csr_matrix(
        (
            np.ones(int(start.sum()), dtype=np.int8),
            (np.zeros(int(start.sum()), dtype=int), np.flatnonzero(start)),
        ),
        shape=(1, S),
    )
    G = sp.bmat(
        [[G, sp.csr_matrix((S, 1), dtype=np.int8)], [src, sp.csr_matrix((1, 1), dtype=np.int8)]],
        format="csr",
    )
    order = csgraph.breadth_first_order(G, S, directed=True, return_predecessors=False)
    reach = np.zeros(S + 1, dtype=bool)
    reach[order] = True
    return reach[:S]


def occupancy_support(cmdp: TabularCMDP, pi: Any) -> np.ndarray:
    """Boolean ``(S, A)``: the exact support of ``d^pi`` (reachable state, ``pi(a|s) > 0``)."""
    pi = check_policy(cmdp, pi)
    return reachable_states(cmdp, pi)[:, None] & (pi > 0)


def concentrability(cmdp: TabularCMDP, pi: Any, pi_b: Any, *, kind: str = "max") -> float:
    """Concentrability of ``pi`` (or the max over a set of policies) w.r.t. ``pi_b``.

    ``kind="max"``: ``C = max_{s,a} d^pi(s,a) / d^{pi_b}(s,a)`` (assumption_1), ``inf`` when
    ``pi`` puts occupancy where ``pi_b`` has none (supports are computed exactly, by
    reachability, not by thresholding floats). ``kind="chi2"``: the L2 variant
    ``E_{d^pi}[d^pi / d^{pi_b}] = sum d^pi^2 / d^{pi_b}`` (>= 1, ``inf`` likewise).

    ``pi`` may be one policy ``(S, A)`` or a sequence / array ``(n, S, A)`` of them.
    """
    if kind not in ("max", "chi2"):
        raise ValueError(f"kind: expected 'max' or 'chi2', got {kind!r}")
    pis = np.asarray(pi, dtype=np.float64)
    if pis.ndim == 2:
        pis = pis[None]
    pi_b = check_policy(cmdp, pi_b, "pi_b")
    d_b = occupancy(cmdp, pi_b)
    supp_b = occupancy_support(cmdp, pi_b)
    best = 0.0
    for k in range(pis.shape[0]):
        p = check_policy(cmdp, pis[k], f"pi[{k}]" if pis.shape[0] > 1 else "pi")
        supp = occupancy_support(cmdp, p)
        if (supp & ~supp_b).any():
            return float("inf")
        d = occupancy(cmdp, p)
        m = supp & (d > 0)
        if (d_b[m] == 0).any():  # structurally covered, but the occupancy underflowed
            return float("inf")
        ratio = d[m] / d_b[m]
        val = float(ratio.max(initial=0.0)) if kind == "max" else float(np.sum(d[m] * ratio))
        best = max(best, val)
    return best
