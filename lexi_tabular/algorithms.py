"""IQL, advantage-weighted extraction and LexiSafe run exactly on a tabular model.

Every network of the paper is replaced by its exact tabular minimiser:

* the IQL critics (eq_3, eq_4; cost versions eq_5, eq_6) are the fixed point of
  ``Q = nu + gamma P V``, ``V(s) = xi-expectile of Q(s, .) under pi_b(.|s)``. With infinite
  data the minimiser of eq_3 is ``Q = nu + gamma P V`` and that of eq_4 is the expectile of
  ``Q(s, a)`` under the dataset's action law at ``s``, i.e. ``pi_b(.|s)``. These critics
  depend on the data only, never on the learned policy;
* the weighted-likelihood policy objectives ``E_{(s,a)~D}[m(s,a) log pi(a|s)]`` are
  maximised in closed form, ``pi(a|s) ∝ pi_b(a|s) m(s,a)`` when ``m >= 0``, or followed by
  exact gradient steps on tabular logits ``theta (S, A)``, ``pi = softmax(theta)``.

Two transcriptions of the policy losses (see docs/paper_notes.md):

* ``variant="intended"`` (default): the cost phase maximises
  ``E_D[exp(-beta_c A^c) log pi]`` (favour low-cost actions), the reward phase maximises
  ``E_D[exp(beta_r A^r - sum_j lam_j A^c_j) log pi]`` (a Lagrangian AWR);
* ``variant="printed"``: the equations exactly as printed. For gradient steps the printed
  losses (the unlabelled ``L^c_pi`` after eq_8, ``L^r_pi`` after eq_11, ``L^c_{pi,j}`` after
  eq_15, ``L^r_pi`` after eq_18) are minimised; for closed-form steps the printed argmax
  forms (``pi_safe`` before eq_8, ``pi_perf`` labelled ``lambda_update``, ``pi^j_safe``
  before eq_15, ``pi_perf`` eq_17) are maximised. Where a printed objective has a negative
  weight its argmax does not exist (the objective is unbounded) and ``ValueError`` says so.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .cmdp import TabularCMDP
from .errors import InvalidDatasetError
from .evaluation import (
    _nu,
    check_policy,
    evaluate,
    evaluate_nu,
    occupancy,
    policy_average,
    q_from_v,
)

__all__ = [
    "expectile_loss",
    "expectile",
    "expectile_weights",
    "IQLCritic",
    "tabular_iql",
    "policy_weights",
    "awr_policy",
    "weighted_loglik",
    "weighted_loglik_grad",
    "LexiSafeResult",
    "lexisafe_tabular",
    "iql_policy",
    "weighted_iql_policy",
    "bc_policy",
    "bc_safe_policy",
    "episode_cost_returns",
]


# ----------------------------------------------------------------------------- expectiles
def expectile_loss(u: np.ndarray, xi: float) -> np.ndarray:
    """``L^2_xi(u) = |xi - 1(u < 0)| u^2`` element-wise (eq_4)."""
    u = np.asarray(u, dtype=np.float64)
    return np.abs(xi - (u < 0)) * u**2


def _check_xi(xi: float) -> float:
    xi = float(xi)
    if not 0.0 < xi < 1.0:
        raise ValueError(f"xi = {xi}: the expectile level must lie in (0, 1)")
    return xi


def expectile(values: np.ndarray, weights: np.ndarray, xi: float) -> np.ndarray:
    """The ``xi``-expectile of ``values`` under ``weights`` along the last axis, exactly.

    Solves ``f(v) = sum_a w_a |xi - 1(q_a < v)| (q_a - v) = 0``, the stationarity condition
    of ``min_v sum_a w_a L^2_xi(q_a - v)`` (eq_4). ``f`` is continuous, piecewise linear and
    strictly decreasing, so: sort ``q``, evaluate ``f`` at every sorted value with cumulative
    sums, take the last ``q_(j)`` with ``f >= 0`` and solve the linear piece on
    ``[q_(j), q_(j+1)]``. Vectorised over leading axes; zero weights are allowed (those
    values do not matter), but each row needs a positive total weight.

    Args:
        values: ``(..., A)``.  weights: ``(..., A)`` nonnegative (broadcast).  xi: in (0, 1).
    """
    xi = _check_xi(xi)
    q = np.asarray(values, dtype=np.float64)
    w = np.broadcast_to(np.asarray(weights, dtype=np.float64), q.shape)
    if (w < 0).any():
        raise ValueError("weights: must be nonnegative")
    if (w.sum(axis=-1) <= 0).any():
        raise ValueError("weights: every row needs a positive total weight")
    order = np.argsort(q, axis=-1, kind="stable")
    qs = np.take_along_axis(q, order, axis=-1)
    ws = np.take_along_axis(w, order, axis=-1)
    W_le = np.cumsum(ws, axis=-1)  # weight of sorted entries 0..j
    M_le = np.cumsum(ws * qs, axis=-1)
    W, M = W_le[..., -1:], M_le[..., -1:]
    W_lt, M_lt = W_le - ws, M_le - ws * qs  # entries strictly before j
    f = (1 - xi) * (M_lt - qs * W_lt) + xi * ((M - M_lt) - qs * (W - W_lt))
    j = np.maximum((f >= 0).sum(axis=-1, keepdims=True) - 1, 0)
    Wj = np.take_along_axis(W_le, j, axis=-1)
    Mj = np.take_along_axis(M_le, j, axis=-1)
    num = (1 - xi) * Mj + xi * (M - Mj)
    den = (1 - xi) * Wj + xi * (W - Wj)
    return (num / den)[..., 0]


def expectile_weights(values: np.ndarray, weights: np.ndarray, xi: float) -> np.ndarray:
    """Weights ``mu (..., A)`` (rows sum to 1) with ``mu . q = expectile(q, w, xi)``.

    ``mu_a ∝ w_a |xi - 1(q_a < v)|`` at ``v`` the expectile: the stationarity condition makes
    the expectile this weighted mean. For ``xi >= 1/2`` the expectile is a coherent risk
    measure, the maximum of ``mu . q`` over a convex set that contains these ``mu`` (the
    maximiser), so iterating "evaluate mu, recompute mu" is policy iteration.
    """
    q = np.asarray(values, dtype=np.float64)
    w = np.broadcast_to(np.asarray(weights, dtype=np.float64), q.shape)
    v = expectile(q, w, xi)
    tau = np.where(q < v[..., None], 1.0 - xi, xi)
    mu = w * tau
    return mu / mu.sum(axis=-1, keepdims=True)


# ----------------------------------------------------------------------------- IQL critics
@dataclass(frozen=True, eq=False)
class IQLCritic:
    """Exact tabular IQL critic for one signal.

    Attributes:
        Q: ``(S, A)``, ``Q = nu + gamma P V`` (eq_3 / eq_5 at their minimum).
        V: ``(S,)``, the ``xi``-expectile of ``Q(s, .)`` under ``pi_b`` (eq_4 / eq_6).
        A: the advantage ``Q - V`` ``(S, A)``.
        xi: the expectile level.  n_iter: iterations used.
        residual: ``||T V - V||_inf`` at the end (the error is at most residual/(1-gamma)).
    """

    Q: np.ndarray
    V: np.ndarray
    A: np.ndarray
    xi: float
    n_iter: int
    residual: float


def tabular_iql(
    model: TabularCMDP,
    pi_b: np.ndarray,
    *,
    nu: Any = None,
    xi: float = 0.7,
    tol: float = 1e-10,
    method: str = "newton",
    max_iter: int | None = None,
) -> IQLCritic:
    """The exact IQL critic: the fixed point of ``V = E^{pi_b}_xi[nu + gamma P V]``.

    Implements the minimisers of eq_3 / eq_4 (reward, ``nu=None``) and eq_5 / eq_6 (a cost
    index or any ``(S, A)`` signal ``nu``). The operator ``T V = expectile(nu + gamma P V)``
    is a ``gamma``-contraction in the sup norm, because the expectile is monotone and
    translation-equivariant (``E(q + c) = E(q) + c``).

    ``method="fixed_point"`` iterates ``T`` until ``||T V - V|| <= tol (1 - gamma)``, which
    bounds the error by ``tol``. ``method="newton"`` (default) alternates exact evaluation of
    the weights ``mu = expectile_weights(Q)`` (a linear solve, like policy evaluation) with
    recomputing ``mu`` — policy iteration for the max (``xi >= 1/2``) or min (``xi < 1/2``)
    dual form — and falls back to fixed-point iteration if the residual stops falling.
    ``pi_b`` is the behaviour (or empirical behaviour) policy whose action law weights the
    expectile.
    """
    xi = _check_xi(xi)
    pi_b = check_policy(model, pi_b, "pi_b")
    if method not in ("newton", "fixed_point"):
        raise ValueError(f"method = {method!r}: expected 'newton' or 'fixed_point'")
    nu_arr = _nu(model, nu)
    g = model.gamma
    stop = tol * (1.0 - g)

    def T(V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        Q = q_from_v(model, nu_arr, V)
        return expectile(Q, pi_b, xi), Q

    V = policy_average(pi_b, nu_arr) / (1.0 - g)
    n_iter = 0
    TV, Q = T(V)
    res = float(np.max(np.abs(TV - V)))
    if method == "newton":
        for _ in range(100):
            if res <= stop:
                break
            mu = expectile_weights(Q, pi_b, xi)
            V_new, _ = evaluate_nu(model, mu, nu_arr)
            TV_new, Q_new = T(V_new)
            res_new = float(np.max(np.abs(TV_new - V_new)))
            n_iter += 1
            if res_new >= res:
                break
            V, TV, Q, res = V_new, TV_new, Q_new, res_new
    if max_iter is None:
        span = float(np.ptp(nu_arr)) / (1.0 - g) + 1.0
        max_iter = int(np.ceil(np.log(stop / span) / np.log(max(g, 1e-12)))) + 100
    k = 0
    while res > stop and k < max_iter:
        V = TV
        TV, Q = T(V)
        res = float(np.max(np.abs(TV - V)))
        k += 1
    n_iter += k
    if res > stop:
        warnings.warn(
            f"tabular_iql: residual {res:.3g} above {stop:.3g} after {n_iter} iterations",
            RuntimeWarning,
            stacklevel=2,
        )
    Q = q_from_v(model, nu_arr, V)
    return IQLCritic(Q=Q, V=V, A=Q - V[:, None], xi=xi, n_iter=n_iter, residual=res)


# ----------------------------------------------------------------------------- policy steps
_VARIANTS = ("intended", "printed")


def policy_weights(
    phase: str,
    *,
    A_r: np.ndarray | None = None,
    A_c: np.ndarray | None = None,
    lam: np.ndarray | None = None,
    j: int = 0,
    beta_r: float = 1.0,
    beta_c: Any = 1.0,
    variant: str = "intended",
    form: str = "loss",
    algorithm: str = "MC",
) -> tuple[float, np.ndarray]:
    """The weight ``m = sign * exp(log_abs)`` of the objective ``E_D[m log pi]`` to maximise.

    Args:
        phase: ``"cost"`` (phase ``j``) or ``"reward"``.
        A_r: reward advantage ``(S, A)``.  A_c: cost advantages ``(K, S, A)``.
        lam: multipliers ``(K,)``.  beta_r, beta_c: inverse temperatures (``beta_c`` scalar
            or ``(K,)``, the paper's ``beta^j_c``).
        variant: ``"intended"`` or ``"printed"``.
        form: printed variant only: ``"loss"`` (the loss minimised by a gradient step) or
            ``"argmax"`` (the printed closed-form target).
        algorithm: printed argmax of the reward phase only: ``"SC"`` (label
            ``lambda_update``) or ``"MC"`` (eq_17).

    Returns ``(sign, log_abs)``:

    ============  =========  =========================================================
    variant       phase      objective maximised (m)
    ============  =========  =========================================================
    intended      cost j     ``exp(-beta_c A^c_j)``
    intended      reward     ``exp(beta_r A^r - sum_j lam_j A^c_j)``
    printed loss  cost j     ``exp(-beta_c A^c_j)`` (minimise ``E[-exp(-beta_c A^c) log pi]``)
    printed loss  reward     ``-exp(beta_r A^r - sum_j lam_j A^c_j)`` (minimise
                             ``E[exp(beta_r (A^r - lam/beta_r A^c)) log pi]``)
    printed argm  cost j     ``exp(+beta_c A^c_j)`` (``pi_safe``, ``pi^j_safe``)
    printed argm  reward SC  ``-exp(beta_r A^r + lam A^c)`` (label ``lambda_update``)
    printed argm  reward MC  ``exp(beta_r A^r - sum_j lam_j A^c_j)`` (eq_17)
    ============  =========  =========================================================
    """
    if variant not in _VARIANTS:
        raise ValueError(f"variant = {variant!r}: expected one of {_VARIANTS}")
    if form not in ("loss", "argmax"):
        raise ValueError(f"form = {form!r}: expected 'loss' or 'argmax'")
    if phase == "cost":
        if A_c is None:
            raise ValueError("A_c: needed for the cost phase")
        b = float(np.broadcast_to(np.asarray(beta_c, dtype=np.float64), (A_c.shape[0],))[j])
        if variant == "printed" and form == "argmax":
            return 1.0, b * A_c[j]
        return 1.0, -b * A_c[j]
    if phase != "reward":
        raise ValueError(f"phase = {phase!r}: expected 'cost' or 'reward'")
    if A_r is None:
        raise ValueError("A_r: needed for the reward phase")
    K = 0 if A_c is None else A_c.shape[0]
    lam = np.zeros(K) if lam is None else np.asarray(lam, dtype=np.float64).reshape(K)
    pen = np.einsum("k,ksa->sa", lam, A_c) if K else 0.0
    if variant == "intended":
        return 1.0, beta_r * A_r - pen
    if form == "loss":
        return -1.0, beta_r * A_r - pen
    if algorithm == "SC":
        return -1.0, beta_r * A_r + pen
    return 1.0, beta_r * A_r - pen


def awr_policy(pi_b: np.ndarray, sign: float, log_abs: np.ndarray) -> np.ndarray:
    """Closed-form maximiser of ``sum_a pi_b(a|s) m(s,a) log pi(a|s)`` per state.

    For ``m = exp(log_abs) > 0`` it is ``pi(a|s) ∝ pi_b(a|s) m(s, a)`` (computed in the log
    domain, so large ``beta`` does not overflow). For a negative weight (``sign < 0``) the
    objective is unbounded above (send ``pi(a|s) -> 0`` on a data action) and there is no
    maximiser: ``ValueError``.
    """
    if sign < 0:
        raise ValueError(
            "awr_policy: the weight is negative, so E_D[m log pi] is unbounded above and has no "
            "argmax (the printed pi_perf of label lambda_update, or a printed loss used as an "
            "argmax); use policy_step='gradient' to follow the printed loss instead"
        )
    pi_b = np.asarray(pi_b, dtype=np.float64)
    with np.errstate(divide="ignore"):
        z = np.log(pi_b) + log_abs
    z = z - z.max(axis=1, keepdims=True)
    p = np.exp(z)
    return p / p.sum(axis=1, keepdims=True)


def weighted_loglik(pi: np.ndarray, d_sa: np.ndarray, sign: float, log_abs: np.ndarray) -> float:
    """``E_{(s,a)~D}[m log pi] = sum_{s,a} d_sa m log pi`` (terms with ``d_sa = 0`` skipped)."""
    m = sign * np.exp(log_abs)
    mask = d_sa > 0
    with np.errstate(divide="ignore"):
        return float(np.sum(d_sa[mask] * m[mask] * np.log(pi[mask])))


def weighted_loglik_grad(
    theta: np.ndarray, d_sa: np.ndarray, sign: float, log_abs: np.ndarray
) -> np.ndarray:
    """Gradient in the logits of ``sum d_sa m log softmax(theta)``:
    ``d_sa m - (sum_a d_sa m) pi``."""
    pi = _softmax(theta)
    g = d_sa * (sign * np.exp(log_abs))
    return g - g.sum(axis=1, keepdims=True) * pi


def _softmax(theta: np.ndarray) -> np.ndarray:
    z = theta - theta.max(axis=1, keepdims=True)
    p = np.exp(z)
    return p / p.sum(axis=1, keepdims=True)


# ----------------------------------------------------------------------------- LexiSafe
@dataclass(frozen=True, eq=False)
class LexiSafeResult:
    """What ``lexisafe_tabular`` returns.

    Attributes:
        policy: the final policy ``(S, A)``.  theta: its logits.  lam: final multipliers (K,).
        history: per iteration ``t`` (after its updates): ``"J_r"`` (T,), ``"J_c"`` (T, K),
            ``"lam"`` (T, K), ``"C_hat"`` (T, K), ``"C_tilde"`` (T, K), all exact on the
            evaluation model (``true_model``, else ``model``).
        critic_r, critics_c: the IQL critics used.  config: the settings.
    """

    policy: np.ndarray
    theta: np.ndarray
    lam: np.ndarray
    history: dict[str, np.ndarray]
    critic_r: IQLCritic
    critics_c: list[IQLCritic]
    config: dict[str, Any] = field(default_factory=dict)


def lexisafe_tabular(
    model: TabularCMDP,
    pi_b: np.ndarray,
    kappa: Any = None,
    *,
    true_model: TabularCMDP | None = None,
    d_sa: np.ndarray | None = None,
    variant: str = "intended",
    policy_step: str = "closed_form",
    algorithm: str | None = None,
    n_iter: int = 100,
    xi: float = 0.7,
    xi_c: float | None = None,
    beta_r: float = 1.0,
    beta_c: Any = 1.0,
    lr_c: float = 1.0,
    lr_r: float = 1.0,
    nu_lam: float = 1e-4,
    lam0: Any = 0.0,
    alpha: float = 1.0,
    cost_estimate: str = "dataset_value",
    theta0: Any = "uniform",
) -> LexiSafeResult:
    """LexiSafe-SC (Algorithm 1, ``alg:algorithm``) or LexiSafe-MC (Algorithm 2,
    ``alg:lexisafe_multi_single_theta_clean``) with exact tabular steps.

    Each iteration follows the paper's order. The critic updates (Alg. 1 lines 3-8, Alg. 2
    lines 4-7) are at their fixed points from the start (IQL critics depend on the data
    only, via ``model`` and ``pi_b``, not on the policy). Then:

    * SC: cost step (lines 9-11), ``lam <- max(0, lam + nu_lam (C_hat - kappa))``
      (line 13), reward step (lines 14-15);
    * MC: ``C_hat_j`` (line 9), ``C_tilde_j = (1 - alpha) J_tilde_j + alpha C_hat_j``
      (line 10; ``J_tilde_j`` is the previous ``C_tilde_j``, started at ``C_hat_j``), then for
      each cost ``j`` in priority order: ``lam_j`` update with ``C_tilde_j`` (line 12), cost
      step ``j`` (lines 13-14); then the reward step (lines 15-17).

    A "step" is either ``policy_step="closed_form"`` (the policy becomes the phase's
    argmax, ``awr_policy``) or ``"gradient"``: ``theta <- theta - lr * grad L`` exactly on
    tabular logits, with ``L = -E_D[m log pi_theta]`` (``lr_c`` for cost steps, ``lr_r`` for
    the reward step; the paper's ``nu_c``, ``nu_r``).

    ``cost_estimate`` (the batch quantity of line 9 / ``hat C(tau)``):
    ``"dataset_value"`` (the paper's): ``C_hat_j = E_{s~D}[V^c_j(s)]``, the IQL cost value
    averaged over the states of ``D`` — an estimate of the expectile (not the policy's)
    cost value under the data's state law, constant over iterations since IQL critics do not
    depend on the policy; ``"policy_exact"``: ``C_hat_j = J_c_j(pi_theta)`` of the current
    policy, computed exactly on ``model``.

    Args:
        model: the model the learner has (the true one, or ``EmpiricalModel.to_cmdp()``).
        pi_b: behaviour policy for the critics' expectiles and the AWR prior (true or
            ``EmpiricalModel.pi_b_hat``).
        kappa: thresholds ``(K,)`` (default ``model.kappa``).
        true_model: where the reported ``J_r``, ``J_c`` are computed (default ``model``).
        d_sa: the data law ``(S, A)`` of ``E_{(s,a)~D}`` (default ``d^{pi_b}`` on ``model``;
            pass ``counts / N`` for a dataset). Only gradient steps use it; closed-form steps
            extend ``pi_b m`` to states outside ``D`` as well.
        variant: ``"intended"`` or ``"printed"`` (``policy_weights``).
        algorithm: ``"SC"`` (needs K = 1) or ``"MC"``; default SC for one cost, else MC.
        xi, xi_c: expectiles of the reward and cost critics (``xi_c`` defaults to ``xi``:
            the paper uses 0.7 for both). beta_r, beta_c: inverse temperatures.
        nu_lam, lam0, alpha: the multiplier step, start, and smoothing constant (``alpha``
            is not in the paper's table; 1 means no smoothing).
        theta0: ``"uniform"`` (zero logits), ``"behaviour"`` (``log pi_b``) or an array.
    """
    pi_b = check_policy(model, pi_b, "pi_b")
    K = model.K
    if K < 1:
        raise ValueError("model: LexiSafe needs at least one cost")
    kappa = model.kappa if kappa is None else np.asarray(kappa, dtype=np.float64).reshape(-1)
    if kappa.shape != (K,):
        raise ValueError(f"kappa: expected {K} thresholds, got shape {kappa.shape}")
    if algorithm is None:
        algorithm = "SC" if K == 1 else "MC"
    if algorithm not in ("SC", "MC") or (algorithm == "SC" and K != 1):
        raise ValueError(f"algorithm = {algorithm!r}: 'SC' (K = 1) or 'MC'")
    if policy_step not in ("closed_form", "gradient"):
        raise ValueError(f"policy_step = {policy_step!r}: 'closed_form' or 'gradient'")
    if cost_estimate not in ("dataset_value", "policy_exact"):
        raise ValueError(f"cost_estimate = {cost_estimate!r}: 'dataset_value' or 'policy_exact'")
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha = {alpha}: must lie in [0, 1]")
    xi_c = xi if xi_c is None else xi_c
    eval_model = model if true_model is None else true_model
    critic_r = tabular_iql(model, pi_b, nu=None, xi=xi)
    critics_c = [tabular_iql(model, pi_b, nu=j, xi=xi_c) for j in range(K)]
    A_r = critic_r.A
    A_c = np.stack([cr.A for cr in critics_c])
    if d_sa is None:
        d_sa = occupancy(model, pi_b)
    d_sa = np.asarray(d_sa, dtype=np.float64)
    d_s = d_sa.sum(axis=1) / d_sa.sum()
    V_c_data = np.array([float(d_s @ cr.V) for cr in critics_c])
    form = "argmax" if policy_step == "closed_form" else "loss"
    if isinstance(theta0, str):
        if theta0 == "uniform":
            theta = np.zeros((model.S, model.A))
        elif theta0 == "behaviour":
            with np.errstate(divide="ignore"):
                theta = np.log(pi_b)
        else:
            raise ValueError(f"theta0 = {theta0!r}: 'uniform', 'behaviour' or an array")
    else:
        theta = np.array(theta0, dtype=np.float64, copy=True)
    lam = np.broadcast_to(np.asarray(lam0, dtype=np.float64), (K,)).copy()
    wkw = dict(beta_r=beta_r, beta_c=beta_c, variant=variant, form=form, algorithm=algorithm)

    def step(theta: np.ndarray, sign: float, log_abs: np.ndarray, lr: float) -> np.ndarray:
        if policy_step == "closed_form":
            with np.errstate(divide="ignore"):
                return np.log(awr_policy(pi_b, sign, log_abs))
        return theta + lr * weighted_loglik_grad(theta, d_sa, sign, log_abs)

    def c_hat(theta: np.ndarray) -> np.ndarray:
        if cost_estimate == "dataset_value":
            return V_c_data.copy()
        return evaluate(model, _softmax(theta)).J_c.copy()

    hist: dict[str, list] = {k: [] for k in ("J_r", "J_c", "lam", "C_hat", "C_tilde")}
    J_tilde = None
    for _t in range(n_iter):
        C_hat = c_hat(theta)
        if algorithm == "SC":
            C_tilde = C_hat
            theta = step(theta, *policy_weights("cost", A_c=A_c, j=0, **wkw), lr_c)
            lam = np.maximum(0.0, lam + nu_lam * (C_tilde - kappa))
        else:
            C_tilde = C_hat if J_tilde is None else (1 - alpha) * J_tilde + alpha * C_hat
            J_tilde = C_tilde
            for j in range(K):
                lam[j] = max(0.0, lam[j] + nu_lam * (C_tilde[j] - kappa[j]))
                theta = step(theta, *policy_weights("cost", A_c=A_c, j=j, **wkw), lr_c)
        theta = step(theta, *policy_weights("reward", A_r=A_r, A_c=A_c, lam=lam, **wkw), lr_r)
        vals = evaluate(eval_model, _softmax(theta))
        hist["J_r"].append(vals.J_r)
        hist["J_c"].append(vals.J_c.copy())
        hist["lam"].append(lam.copy())
        hist["C_hat"].append(C_hat)
        hist["C_tilde"].append(np.asarray(C_tilde).copy())
    history = {k: np.array(v) for k, v in hist.items()}
    config = dict(
        variant=variant,
        policy_step=policy_step,
        algorithm=algorithm,
        n_iter=n_iter,
        xi=xi,
        xi_c=xi_c,
        beta_r=beta_r,
        beta_c=beta_c,
        lr_c=lr_c,
        lr_r=lr_r,
        nu_lam=nu_lam,
        alpha=alpha,
        cost_estimate=cost_estimate,
        kappa=kappa.tolist(),
    )
    return LexiSafeResult(
        policy=_softmax(theta),
        theta=theta,
        lam=lam,
        history=history,
        critic_r=critic_r,
        critics_c=critics_c,
        config=config,
    )


# ----------------------------------------------------------------------------- baselines
def iql_policy(
    model: TabularCMDP, pi_b: np.ndarray, *, xi: float = 0.7, beta_r: float = 1.0
) -> np.ndarray:
    """IQL on the reward alone: ``pi ∝ pi_b exp(beta_r A^r)`` with the exact IQL critic."""
    critic = tabular_iql(model, pi_b, xi=xi)
    return awr_policy(pi_b, 1.0, beta_r * critic.A)


def weighted_iql_policy(
    model: TabularCMDP,
    pi_b: np.ndarray,
    w: Any,
    *,
    xi: float = 0.7,
    beta: float = 1.0,
) -> np.ndarray:
    """The flat ablation: IQL on ``r - sum_j w_j c_j`` and ``pi ∝ pi_b exp(beta A)``."""
    w = np.broadcast_to(np.asarray(w, dtype=np.float64), (model.K,))
    nu = model.r - np.einsum("k,ksa->sa", w, model.c)
    critic = tabular_iql(model, pi_b, nu=nu, xi=xi)
    return awr_policy(pi_b, 1.0, beta * critic.A)


def bc_policy(dataset: Any) -> np.ndarray:
    """BC-All: the maximum-likelihood tabular policy ``n(s, a) / n(s)`` (uniform where unseen)."""
    return dataset.empirical_model().pi_b_hat


def episode_cost_returns(
    dataset: Any, *, gamma: float | None = None, discounted: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Per-episode cost returns ``(n_episodes, K)`` and each row's episode index ``(N,)``.

    An episode is a run of rows from an episode start (``OfflineDataset.episode_starts``);
    its return is ``sum_t gamma^t c_t`` from its first row (``discounted``), else
    ``sum_t c_t``.
    """
    starts = dataset.episode_starts()
    N = len(dataset)
    ep = np.zeros(N, dtype=np.int64)
    ep[starts[1:]] = 1
    ep = np.cumsum(ep)
    t = np.arange(N) - starts[ep]
    if discounted:
        g = dataset.metadata.get("gamma") if gamma is None else gamma
        if g is None:
            raise InvalidDatasetError("metadata: no 'gamma' recorded; pass gamma=")
        disc = float(g) ** t
    else:
        disc = np.ones(N)
    C = dataset.cost_matrix * disc[:, None]
    ret = np.stack(
        [np.bincount(ep, weights=C[:, j], minlength=starts.size) for j in range(C.shape[1])], axis=1
    )
    return ret, ep


def bc_safe_policy(
    dataset: Any,
    kappa: Any,
    *,
    gamma: float | None = None,
    discounted: bool = True,
) -> np.ndarray:
    """BC-Safe: BC on the episodes whose cost return is within ``kappa`` for every cost.

    The returns are discounted from each episode's first row by default, the units of
    ``kappa`` on ``J_c`` (DSRL filters on the undiscounted episode cost: ``discounted=False``).
    Episodes cut by ``timeouts`` count with the part observed. States never visited by a
    kept episode get the uniform policy. ``ValueError`` if no episode is safe.
    """
    ret, ep = episode_cost_returns(dataset, gamma=gamma, discounted=discounted)
    kappa = np.broadcast_to(np.asarray(kappa, dtype=np.float64), (ret.shape[1],))
    safe = (ret <= kappa).all(axis=1)
    if not safe.any():
        raise ValueError(f"bc_safe_policy: no episode has cost return within kappa = {kappa}")
    keep = safe[ep]
    S, A = dataset.n_states, dataset.n_actions
    counts = np.bincount(dataset.states[keep] * A + dataset.actions[keep], minlength=S * A)
    counts = counts.reshape(S, A).astype(np.float64)
    n_s = counts.sum(axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n_s > 0, counts / n_s, 1.0 / A)
