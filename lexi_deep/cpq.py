"""Deep CPQ (Xu, Zhan, Zhu 2022, "Constraints Penalized Q-learning for Safe Offline RL"),
discrete and continuous actions, for G agents.

Per step, for each agent (``kappa_k`` the thresholds of ``LexiSafeConfig``, on the
discounted cost value, the units of ``Q_c``):

1. **Behaviour model.** Continuous actions: a conditional VAE ``(s, a) -> z -> a`` (encoder
   and decoder ``EnsembleMLP``s, latent dimension ``2 * action_dim``), loss
   ``||a_hat - a||^2 + vae_beta KL(q(z|s,a) || N(0, I))``. Discrete actions: a categorical
   behaviour classifier ``pi_hat_b(a|s)`` (a ``CategoricalPolicy``) trained by NLL on the
   batches, the discrete counterpart of the VAE's density model.
2. **Cost critics** ``Q_c_k`` (twins, the max over twins used downstream): TD on
   ``c_k + gamma (1 - done) Q_c_k^target(s', a')``, ``a' ~ pi(.|s')``, minus the OOD penalty
   ``exp(log_alpha_k) (Q_c_k^OOD - qc_scale kappa_k)`` that pushes the cost value of
   out-of-distribution actions up, where ``Q_c_k^OOD`` is the mean of ``Q_c_k`` over the OOD
   actions of the batch:

   - continuous: ``n_action_samples`` actions ``a ~ pi(.|s)`` per batch state, scored by the
     encoder's KL; the samples at or above the batch's ``ood_quantile`` of that KL are
     the OOD ones (OSRL's rule; the mean is over those samples only);
   - discrete: every action with ``pi_hat_b(a|s) < ood_prob`` at a batch state is OOD (the
     actions outside the data's support at ``s``, the support estimated by the classifier:
     with one-hot states and the classifier at its NLL optimum, ``pi_hat_b`` is the
     empirical ``n(s, a) / n(s)``, so the OOD actions are exactly the unseen pairs).

   ``log_alpha_k += alpha_lr exp(log_alpha_k) (qc_scale kappa_k - Q_c_k^OOD)``, clipped to
   ``[-5, 5]`` (OSRL's dual step). No OOD action in a batch: no penalty, no step.
3. **Reward critic** (twins, the min over twins): TD on the constraints-penalised target
   ``r + gamma (1 - done) E_{a' ~ pi(.|s')}[1{Q_c^target(s', a') <= kappa} Q_r^target(s', a')]``
   (``reward_target``; the indicator requires every cost, ``Q_c`` the max over twins): the
   value of a next action in the unsafe set is 0.
4. **Policy**: maximise ``E_{a ~ pi(.|s)}[1{Q_c(s, a) <= kappa} Q_r(s, a)]`` (the reward
   value on the safe set): exactly over the categorical policy's actions, by a
   reparameterised sample ``a = mean + std * noise`` for the Gaussian one.

Targets track the critics by Polyak averaging (``tau``). Critics: ``Critics`` with ``1 + K``
objectives (reward first); its ``v`` networks are not used. Hyperparameters shared with
``LexiSafeConfig``: ``gamma``, ``kappa``, ``critic_lr`` (critics and behaviour model),
``actor_lr``, ``tau``, ``hidden``, ``n_layers``, ``twin_critics``, ``n_agents``, ``seed``,
``device``; CPQ's own are ``CPQConfig``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from .buffer import Batch
from .config import LexiSafeConfig
from .losses import batch_mean
from .networks import CategoricalPolicy, Critics, EnsembleMLP, soft_update

__all__ = [
    "CPQConfig",
    "CPQTrainer",
    "ConditionalVAE",
    "build_cpq_networks",
    "reward_target",
    "safe_mask",
    "discrete_ood_mask",
]

#: Bounds of ``log_alpha`` (OSRL's clip).
LOG_ALPHA_BOUNDS = (-5.0, 5.0)


@dataclass(frozen=True)
class CPQConfig:
    """CPQ's own hyperparameters (defaults: OSRL's CPQ configuration where it has one)."""

    qc_scale: float = 1.5
    """The OOD penalty raises ``Q_c`` of OOD actions towards ``qc_scale * kappa`` (OSRL: 1.5)."""
    alpha_lr: float = 1e-4
    """Step size of the dual update of ``log_alpha`` (OSRL: 1e-4)."""
    log_alpha_init: float = 0.0
    """Initial ``log_alpha`` of every cost (OSRL: 0)."""
    vae_beta: float = 0.5
    """Weight of the VAE's KL term (OSRL: 0.5); continuous actions only."""
    n_action_samples: int = 10
    """Actions sampled from pi per batch state for the OOD test (OSRL: 10); continuous only."""
    ood_quantile: float = 0.75
    """Samples at or above this quantile of the encoder KL are OOD (OSRL: 0.75); continuous."""
    ood_prob: float = 0.01
    """Discrete actions: ``pi_hat_b(a|s)`` below this is out of the data's support."""

    def __post_init__(self) -> None:
        def need(ok: bool, name: str, rule: str) -> None:
            if not ok:
                raise ValueError(f"{name} = {getattr(self, name)!r}: {rule}")

        for name in ("qc_scale", "alpha_lr", "vae_beta"):
            v = getattr(self, name)
            need(math.isfinite(v) and v >= 0, name, "must be finite and >= 0")
        need(math.isfinite(self.log_alpha_init), "log_alpha_init", "must be finite")
        need(
            isinstance(self.n_action_samples, int) and self.n_action_samples >= 1,
            "n_action_samples",
            "must be an integer >= 1",
        )
        need(0.0 < self.ood_quantile < 1.0, "ood_quantile", "must lie in (0, 1)")
        need(0.0 < self.ood_prob < 1.0, "ood_prob", "must lie in (0, 1)")


class ConditionalVAE(nn.Module):
    """The behaviour model of continuous actions: encoder ``(s, a) -> (mu_z, log_std_z)``,
    decoder ``(s, z) -> max_action tanh(.)``, one member per agent."""

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        *,
        hidden: int,
        n_layers: int,
        n_agents: int,
        generator: torch.Generator,
        max_action: float = 1.0,
    ):
        super().__init__()
        self.latent_dim = 2 * action_dim
        m = (n_agents,)
        self.encoder = EnsembleMLP(
            obs_dim + action_dim, 2 * self.latent_dim, hidden, n_layers, m, generator
        )
        self.decoder = EnsembleMLP(obs_dim + self.latent_dim, action_dim, hidden, n_layers, m,
                                   generator)  # fmt: skip
        self.max_action = float(max_action)

    def encode(self, obs: torch.Tensor, act: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Latent mean and standard deviation ``(G, N, latent)`` (log std clipped to [-4, 15])."""
        out = self.encoder(torch.cat([obs, act], dim=-1))
        mu, log_std = out.split(self.latent_dim, dim=-1)
        return mu, log_std.clamp(-4.0, 15.0).exp()

    def kl(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """``KL(q(z|s,a) || N(0, I))`` per row ``(G, N)``: the OOD score of ``(s, a)``."""
        mu, std = self.encode(obs, act)
        return 0.5 * (mu**2 + std**2 - 1.0 - 2.0 * std.log()).sum(-1)

    def loss(
        self, obs: torch.Tensor, act: torch.Tensor, beta: float, generator: torch.Generator
    ) -> torch.Tensor:
        """``mean(||a_hat - a||^2) + beta mean(KL)`` per agent ``(G,)``."""
        mu, std = self.encode(obs, act)
        noise = torch.randn(mu.shape, generator=generator).to(mu.device)
        z = mu + std * noise
        recon = self.max_action * torch.tanh(self.decoder(torch.cat([obs, z], dim=-1)))
        kl = 0.5 * (mu**2 + std**2 - 1.0 - 2.0 * std.log()).sum(-1)
        return ((recon - act) ** 2).mean(-1).mean(-1) + beta * kl.mean(-1)


def build_cpq_networks(
    config: LexiSafeConfig,
    options: CPQConfig,
    obs_dim: int,
    action_dim: int,
    discrete: bool,
    n_costs: int,
    generator: torch.Generator,
    max_action: float = 1.0,
) -> tuple[Critics, nn.Module]:
    """The critics (``1 + n_costs`` objectives) and the behaviour model (a categorical
    classifier for discrete actions, a ``ConditionalVAE`` for continuous ones), drawn from
    ``generator`` on the CPU."""
    critics = Critics(
        obs_dim,
        action_dim,
        discrete,
        1 + n_costs,
        hidden=config.hidden,
        n_layers=config.n_layers,
        twin=config.twin_critics,
        n_agents=config.n_agents,
        generator=generator,
    )
    kw = dict(hidden=config.hidden, n_layers=config.n_layers, n_agents=config.n_agents,
              generator=generator)  # fmt: skip
    if discrete:
        return critics, CategoricalPolicy(obs_dim, action_dim, **kw)
    return critics, ConditionalVAE(obs_dim, action_dim, max_action=max_action, **kw)


def safe_mask(q_c: torch.Tensor, kappa: torch.Tensor) -> torch.Tensor:
    """``1{Q_c_k <= kappa_k for every k}`` as a float: ``q_c`` ``(G, K, ...)``, ``kappa``
    ``(K,)`` -> ``(G, ...)``."""
    shape = (1, -1) + (1,) * (q_c.dim() - 2)
    return (q_c <= kappa.view(shape)).all(dim=1).to(q_c.dtype)


def reward_target(
    rew: torch.Tensor,
    not_done: torch.Tensor,
    gamma: float,
    q_r_next: torch.Tensor,
    q_c_next: torch.Tensor,
    kappa: torch.Tensor,
    probs_next: torch.Tensor | None = None,
) -> torch.Tensor:
    """CPQ's constraints-penalised target ``r + gamma (1 - done) E_{a'}[1{Q_c(s', a') <=
    kappa} Q_r(s', a')]`` ``(G, N)``.

    ``q_r_next`` ``(G, N)`` and ``q_c_next`` ``(G, K, N)`` at one sampled ``a'`` per row, or,
    with ``probs_next`` ``(G, N, A)`` (a categorical policy at ``s'``), ``(G, N, A)`` and
    ``(G, K, N, A)`` over every action, averaged under ``probs_next``.
    """
    v = safe_mask(q_c_next, kappa) * q_r_next
    if probs_next is not None:
        v = (probs_next * v).sum(-1)
    return rew + gamma * not_done * v


def discrete_ood_mask(probs_b: torch.Tensor, ood_prob: float) -> torch.Tensor:
    """``1{pi_hat_b(a|s) < ood_prob}`` ``(G, N, A)``: the actions outside the data's support."""
    return (probs_b < ood_prob).to(probs_b.dtype)


def _masked_mean(x: torch.Tensor, mask: torch.Tensor, dims: tuple[int, ...]) -> torch.Tensor:
    """``sum(mask x) / sum(mask)`` over ``dims`` (0 where the mask is empty)."""
    n = mask.sum(dims)
    return (mask * x).sum(dims) / n.clamp(min=1.0)


class CPQTrainer:
    """CPQ (module doc) for G agents.

    Args:
        config: the shared hyperparameters (module doc).
        policy: a ``CategoricalPolicy`` or ``GaussianPolicy`` with G agents.
        critics: ``Critics`` with ``1 + K`` objectives (reward, then the K costs).
        behaviour: the behaviour model (``build_cpq_networks``).
        options: ``CPQConfig``.
        optimizer: ``optimizer(params, lr)`` builds an Adam optimiser.
        check: ``check(name, loss, step) -> float`` raises on a non-finite loss.
    """

    def __init__(
        self,
        config: LexiSafeConfig,
        policy: nn.Module,
        critics: Critics,
        behaviour: nn.Module,
        *,
        options: CPQConfig,
        optimizer: Callable[..., torch.optim.Optimizer],
        check: Callable[[str, torch.Tensor, int], float],
    ):
        K = critics.n_objectives - 1
        if K != config.n_costs:
            raise ValueError(f"kappa: {config.n_costs} thresholds for {K} cost column(s)")
        self.config, self.options = config, options
        self.policy, self.critics, self.behaviour = policy, critics, behaviour
        self.discrete = critics.discrete
        self.K = K
        self._check = check
        self.device = next(policy.parameters()).device
        self.critic_opt = optimizer(list(critics.q.parameters()), config.critic_lr)
        self.behaviour_opt = optimizer(behaviour.parameters(), config.critic_lr)
        self.policy_opt = optimizer(policy.parameters(), config.actor_lr)
        self.kappa = torch.tensor(config.kappa, device=self.device)
        self.log_alpha = torch.full(
            (config.n_agents, K), float(options.log_alpha_init), device=self.device
        )
        self.gen = torch.Generator().manual_seed(config.seed + 2)
        self.step = 0

    # -- pieces -------------------------------------------------------------------------
    def _twins(self, q: torch.Tensor) -> torch.Tensor:
        """``(G, T, M, ...)`` -> ``(G, M, ...)``: min over twins (reward), max (costs)."""
        return torch.cat([q[:, :, :1].amin(1), q[:, :, 1:].amax(1)], dim=1)

    def _all_actions(self, obs: torch.Tensor, target: bool) -> torch.Tensor:
        """Discrete: ``Q(s, .)`` ``(G, T, M, N, A)``."""
        net = self.critics.q_target if target else self.critics.q
        return net(obs[:, None, None])

    @torch.no_grad()
    def targets(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
        """The reward target ``(G, N)`` (``reward_target``) and the cost targets
        ``c_k + gamma (1 - done) E_{a'}[Q_c_k^target(s', a')]`` ``(G, K, N)``."""
        cfg = self.config
        if self.discrete:
            q = self._twins(self._all_actions(batch.next_obs, target=True))  # (G, M, N, A)
            p = self.policy.probs(batch.next_obs)  # (G, N, A)
            y_r = reward_target(batch.rew, batch.not_done, cfg.gamma, q[:, 0], q[:, 1:],
                                self.kappa, p)  # fmt: skip
            v_c = (p[:, None] * q[:, 1:]).sum(-1)
        else:
            a = self.policy.act(batch.next_obs, deterministic=False, generator=self.gen)
            q = self._twins(self.critics.q_values(batch.next_obs, a, target=True))  # (G, M, N)
            y_r = reward_target(batch.rew, batch.not_done, cfg.gamma, q[:, 0], q[:, 1:],
                                self.kappa)  # fmt: skip
            v_c = q[:, 1:]
        y_c = batch.cost.transpose(1, 2) + cfg.gamma * batch.not_done[:, None] * v_c
        return y_r, y_c

    def ood_cost_values(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
        """``Q_c^OOD`` ``(G, T, K)``, the online cost critics' mean over the batch's OOD
        actions (module doc, step 2), with gradient; and ``(G,)``: 1 where the agent's batch
        has an OOD action, else 0."""
        opt = self.options
        if self.discrete:
            with torch.no_grad():
                mask = discrete_ood_mask(self.behaviour.probs(batch.obs), opt.ood_prob)
                if batch.weight is not None:  # a compressed batch: rows count by frequency
                    mask = mask * batch.weight[..., None]
            q = self._all_actions(batch.obs, target=False)[:, :, 1:]  # (G, T, K, N, A)
            present = (mask.sum((-2, -1)) > 0).to(q.dtype)
            return _masked_mean(q, mask[:, None, None], (-2, -1)), present
        if batch.weight is not None:
            raise ValueError(
                "cpq with continuous actions: its OOD actions are a quantile of sampled "
                "actions, which a compressed (weighted) batch does not reproduce; train it on "
                "minibatches (full_batch=False)"
            )
        G, N, d = batch.obs.shape
        n = opt.n_action_samples
        obs = batch.obs.unsqueeze(1).expand(G, n, N, d).reshape(G, n * N, d)
        with torch.no_grad():
            a = self.policy.act(obs, deterministic=False, generator=self.gen)
            kl = self.behaviour.kl(obs, a)  # (G, n N)
            q_hi = torch.quantile(kl, opt.ood_quantile, dim=-1, keepdim=True)
            mask = (kl >= q_hi).to(kl.dtype)
        q = self.critics.q_values(obs, a)[:, :, 1:]  # (G, T, K, n N)
        present = (mask.sum(-1) > 0).to(q.dtype)
        return _masked_mean(q, mask[:, None, None], (-1,)), present

    def behaviour_step(self, batch: Batch) -> float:
        """One step of the behaviour model (VAE loss, or the classifier's NLL)."""
        if self.discrete:
            loss = -batch_mean(self.behaviour.log_prob(batch.obs, batch.act), batch.weight).sum()
        else:
            loss = self.behaviour.loss(batch.obs, batch.act, self.options.vae_beta, self.gen)
            loss = loss.sum()
        value = self._check("behaviour_loss", loss, self.step)
        self.behaviour_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.behaviour_opt.step()
        return value / self.config.n_agents

    def critic_step(self, batch: Batch) -> dict[str, float]:
        """One step of the reward and cost critics and of ``log_alpha``."""
        cfg, opt = self.config, self.options
        G = cfg.n_agents
        y_r, y_c = self.targets(batch)
        y = torch.cat([y_r.unsqueeze(1), y_c], dim=1)  # (G, M, N)
        q = self.critics.q_values(batch.obs, batch.act)  # (G, T, M, N)
        td = batch_mean((q - y[:, None]) ** 2, batch.weight)  # (G, T, M)
        qc_ood, present = self.ood_cost_values(batch)  # (G, T, K), (G,)
        qc_thres = opt.qc_scale * self.kappa
        alpha = self.log_alpha.exp()[:, None] * present[:, None, None]  # (G, 1, K)
        penalty = -(alpha * (qc_ood - qc_thres)).sum()
        loss = td.sum() + penalty
        info = {
            "q_loss_reward": self._check("q_loss_reward", td[:, :, 0].sum(), self.step) / G,
            "q_loss_cost": self._check("q_loss_cost", td[:, :, 1:].sum(), self.step) / G,
        }
        self._check("cost_critic_loss", loss, self.step)
        self.critic_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.critic_opt.step()
        soft_update(self.critics.q_target, self.critics.q, cfg.tau)
        with torch.no_grad():
            qc_ood = qc_ood.detach()
            gap = (qc_thres - qc_ood.mean(1)) * present[:, None]  # (G, K)
            self.log_alpha = (self.log_alpha + opt.alpha_lr * self.log_alpha.exp() * gap).clamp(
                *LOG_ALPHA_BOUNDS
            )
        info["ood_present"] = float(present.mean())
        for k in range(self.K):
            info[f"qc_ood{k}"] = float(qc_ood[:, :, k].mean())
            info[f"alpha{k}"] = float(self.log_alpha[:, k].exp().mean())
        return info

    def policy_step(self, batch: Batch) -> float:
        """One step of the policy on ``-E[1{Q_c <= kappa} Q_r]`` (module doc, step 4)."""
        if self.discrete:
            with torch.no_grad():
                q = self._twins(self._all_actions(batch.obs, target=False))  # (G, M, N, A)
                v = safe_mask(q[:, 1:], self.kappa) * q[:, 0]
            loss = -batch_mean((self.policy.probs(batch.obs) * v).sum(-1), batch.weight).sum()
        else:
            a = self.policy.act(batch.obs, deterministic=False, generator=self.gen)
            q = self._twins(self.critics.q_values(batch.obs, a))  # (G, M, N)
            loss = -batch_mean(safe_mask(q[:, 1:].detach(), self.kappa) * q[:, 0], batch.weight)
            loss = loss.sum()
        value = self._check("policy_loss", loss, self.step)
        self.policy_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.policy_opt.step()
        return value / self.config.n_agents

    def update(self, batch: Batch) -> dict[str, float]:
        """One CPQ step: behaviour model, critics and ``log_alpha``, policy."""
        info = {"behaviour_loss": self.behaviour_step(batch)}
        info.update(self.critic_step(batch))
        info["policy_loss"] = self.policy_step(batch)
        self.step += 1
        return info

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume bit-for-bit."""
        return {
            "policy": self.policy.state_dict(),
            "critics": self.critics.state_dict(),
            "behaviour": self.behaviour.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "behaviour_opt": self.behaviour_opt.state_dict(),
            "policy_opt": self.policy_opt.state_dict(),
            "log_alpha": self.log_alpha.clone(),
            "generator": self.gen.get_state(),
            "step": self.step,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what ``state_dict`` returned."""
        self.policy.load_state_dict(state["policy"])
        self.critics.load_state_dict(state["critics"])
        self.behaviour.load_state_dict(state["behaviour"])
        self.critic_opt.load_state_dict(state["critic_opt"])
        self.behaviour_opt.load_state_dict(state["behaviour_opt"])
        self.policy_opt.load_state_dict(state["policy_opt"])
        self.log_alpha = state["log_alpha"].to(self.device, copy=True)
        self.gen.set_state(state["generator"])
        self.step = int(state["step"])
