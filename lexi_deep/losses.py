"""The losses of IQL and LexiSafe as pure tensor functions (eq_3 to eq_18).

Element-wise losses (``expectile_loss``, ``td_loss``) return one value per element and the
caller reduces; policy losses return the batch mean over the last axis. Every reduction over
the batch axis goes through ``batch_mean``: the plain mean of a minibatch, or the mean of a
compressed batch (distinct rows weighted by their frequency, ``ReplayBuffer.compressed``),
which is the same number as the plain mean over the uncompressed rows.

Signs. The paper prints the cost-phase loss (after eq_8, eq_15) as
``E[-exp(-beta_c A^c) log pi]``: a weighted negative log-likelihood whose weight favours
actions with *lower* cost than the value, i.e. cost-minimising AWR. Both variants use it.
The reward-phase loss (after eq_11, eq_18) is printed as
``E[exp(beta_r A^r - sum_j lambda_j A^c_j) log pi]`` with no leading minus: minimising it
pushes probability *away* from high-advantage actions. ``variant="printed"`` keeps that
sign; ``variant="intended"`` (the default) is the weighted NLL
``E[-exp(beta_r A^r - sum_j lambda_j A^c_j) log pi]``, the AWR form of ``pi_perf``.
"""

from __future__ import annotations

import torch

__all__ = [
    "batch_mean",
    "expectile_loss",
    "td_loss",
    "awr_weight",
    "awr_loss",
    "cost_phase_policy_loss",
    "reward_phase_policy_loss",
    "lagrange_update",
    "smooth_cost_estimate",
]


def batch_mean(x: torch.Tensor, weight: torch.Tensor | None = None) -> torch.Tensor:
    """The mean of ``x`` ``(G, ..., N)`` over its last (batch) axis: ``x.mean(-1)``, or with
    row weights ``weight`` ``(G, N)`` (each agent's summing to 1) ``sum_n w_n x_n``."""
    if weight is None:
        return x.mean(-1)
    w = weight.reshape(weight.shape[0], *([1] * (x.ndim - 2)), weight.shape[-1])
    return (x * w).sum(-1)


def expectile_loss(u: torch.Tensor, xi: float | torch.Tensor) -> torch.Tensor:
    """``L^2_xi(u) = |xi - 1(u < 0)| u^2`` element-wise (eq_4, eq_6); ``xi`` broadcasts."""
    xi = torch.as_tensor(xi, dtype=u.dtype)
    return torch.abs(xi - (u < 0).to(u.dtype)) * u * u


def td_loss(
    q: torch.Tensor,
    signal: torch.Tensor,
    v_next: torch.Tensor,
    not_done: torch.Tensor,
    gamma: float | torch.Tensor,
) -> torch.Tensor:
    """``(nu + gamma (1 - done) V(s') - Q(s, a))^2`` element-wise (eq_3 for the reward,
    eq_5 for a cost; ``gamma`` a number or a tensor broadcast against ``q``, one per agent);
    the target is not differentiated."""
    target = (signal + gamma * not_done * v_next).detach()
    return (target - q) ** 2


def awr_weight(x: torch.Tensor, clip: float) -> torch.Tensor:
    """``min(exp(x), clip)``, detached: the advantage weight of AWR."""
    return torch.exp(x.detach()).clamp(max=clip)


def awr_loss(
    log_prob: torch.Tensor,
    x: torch.Tensor,
    clip: float,
    normalize: bool = False,
    weight: torch.Tensor | None = None,
) -> torch.Tensor:
    """Advantage-weighted regression ``-mean(min(exp(x), clip) * log pi(a|s))`` over the
    last axis (IQL's policy extraction with ``x = beta A``). With ``normalize`` the exponent
    is shifted by its maximum over the last axis first (``x - max x``: every weight in
    (0, 1], the loss scaled by one positive constant per batch, the same per-state fixed
    point ``pi ∝ pi_b exp(x)``). ``weight``: row weights of a compressed batch
    (``batch_mean``)."""
    if normalize:
        x = x - x.detach().amax(-1, keepdim=True)
    return -batch_mean(awr_weight(x, clip) * log_prob, weight)


def cost_phase_policy_loss(
    log_prob: torch.Tensor,
    adv_c: torch.Tensor,
    beta_c: float,
    *,
    clip: float,
    lam_prev: torch.Tensor | None = None,
    adv_prev: torch.Tensor | None = None,
    variant: str = "intended",
    normalize: bool = False,
    weight: torch.Tensor | None = None,
) -> torch.Tensor:
    """Cost phase j: ``E[-exp(-beta_c A^c_j) log pi]`` (the loss after eq_8 / eq_15, the same
    in both variants).

    With ``lam_prev`` ``(..., J)`` and ``adv_prev`` ``(..., J, N)`` (the multipliers and
    advantages of the higher-priority costs), the exponent also gets
    ``- sum_i lambda_i A^c_i``: the Lagrange form of the restriction to Pi_{j-1}
    (Definition 3). ``variant`` is accepted for symmetry; both variants agree here.
    ``normalize``, ``weight``: see ``awr_loss``.
    """
    if variant not in ("printed", "intended"):
        raise ValueError(f"variant = {variant!r}: expected 'printed' or 'intended'")
    x = -beta_c * adv_c
    if lam_prev is not None and adv_prev is not None and adv_prev.shape[-2] > 0:
        x = x - (lam_prev.unsqueeze(-1) * adv_prev).sum(-2)
    return awr_loss(log_prob, x, clip, normalize, weight)


def reward_phase_policy_loss(
    log_prob: torch.Tensor,
    adv_r: torch.Tensor,
    adv_c: torch.Tensor,
    lam: torch.Tensor,
    beta_r: float,
    *,
    clip: float,
    variant: str = "intended",
    normalize: bool = False,
    weight: torch.Tensor | None = None,
) -> torch.Tensor:
    """Reward phase: exponent ``beta_r (A^r - sum_j lambda_j / beta_r A^c_j)`` =
    ``beta_r A^r - sum_j lambda_j A^c_j`` (eq_11 / eq_18's loss).

    Shapes: ``log_prob, adv_r`` ``(..., N)``; ``adv_c`` ``(..., K, N)``; ``lam`` ``(..., K)``.
    ``"intended"``: ``E[-w log pi]`` (weighted NLL); ``"printed"``: ``E[+w log pi]``.
    ``normalize``, ``weight``: see ``awr_loss``.
    """
    x = beta_r * adv_r - (lam.unsqueeze(-1) * adv_c).sum(-2)
    if variant == "intended":
        return awr_loss(log_prob, x, clip, normalize, weight)
    if normalize:
        x = x - x.detach().amax(-1, keepdim=True)
    if variant == "printed":
        return batch_mean(awr_weight(x, clip) * log_prob, weight)
    raise ValueError(f"variant = {variant!r}: expected 'printed' or 'intended'")


def lagrange_update(
    lam: torch.Tensor, cost_estimate: torch.Tensor, kappa: torch.Tensor, lr: float
) -> torch.Tensor:
    """``lambda <- max(0, lambda + nu_lambda (C - kappa))`` (``alg:algorithm L13``,
    ``alg:lexisafe_multi_single_theta_clean L12``)."""
    return torch.clamp(lam + lr * (cost_estimate - kappa), min=0.0)


def smooth_cost_estimate(c_tilde: torch.Tensor, c_hat: torch.Tensor, alpha: float) -> torch.Tensor:
    """``tilde C <- (1 - alpha) tilde C + alpha C_hat``
    (``alg:lexisafe_multi_single_theta_clean L10``)."""
    return (1.0 - alpha) * c_tilde + alpha * c_hat
