"""Deep COptiDICE (Lee et al. 2022): the dual of the stationary-distribution-correction
program, learned with a value network ``nu``, Lagrange multipliers ``lambda``, and a policy
extracted by weighted behaviour cloning.

The exact tabular program, its dual and its closed form are in
``lexi_tabular.algorithms.coptidice`` (its docstring has the equations); this module is the
published deep algorithm on minibatches of transitions ``(s, a, r, c, s', done)``. Per step,
for each of the G agents:

1. ``e(s, a, s') = r - lambda . c + gamma (1 - done) nu(s') - nu(s)`` and the closed-form
   correction ``w*(e) = max(0, (f')^{-1}(e / alpha))`` (the paper's closed form, one sample
   of ``s'`` per row);
2. the ``nu`` step (Adam, ``critic_lr``) on the paper's dual loss::

       L(nu) = (1 - gamma) E_{s0}[nu(s0)] + E_B[w* e - alpha f(w*)]

   (``E_{s0}`` over ``set_initial_states``' states and weights; unset, over the batch's
   states, which makes the data's state law the initial distribution);
3. the multiplier step ``lambda <- max(0, lambda + lambda_lr (C_hat - kappa))`` with the
   basic cost estimate ``C_hat_k = E_B[w* c_k] / (1 - gamma)`` (J units, like ``kappa``),
   ``w*`` from before the ``nu`` step. The paper's optional conservative upper bound on the
   cost (a second network ``chi`` and a KL-ball reweighting of the samples,
   ``cost_ub_epsilon`` in OSRL) is **not** implemented;
4. the policy step (Adam, ``actor_lr``) on ``-E_B[w* log pi(a|s)]`` with ``w*`` recomputed
   after the ``nu`` step (no gradient through it).

The minibatch ``e`` uses the sampled ``s'``: with stochastic transitions
``E_{s'}[h(e)] != h(E_{s'} e)`` for the convex ``h(e) = max_w [w e - alpha f(w)]``
(double sampling), so the learned saddle point is the tabular program's only for
deterministic transitions; otherwise it is the minimiser of the one-sample objective above
(``tests/test_coptidice.py`` compares the deep algorithm with each, exactly computed).

Discrete actions: a categorical policy (``CategoricalPolicy``); continuous: the Gaussian
policy (``GaussianPolicy``); ``nu`` is an ``EnsembleMLP`` with one member per agent. The
trainer is built by ``lexi_deep.build_trainer(..., algorithm="coptidice")``, which hands in
the policy, the ``nu`` network, the optimiser factory and the loss check (so that a
non-finite loss raises ``NonFiniteLossError``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch

from .buffer import Batch, initial_state_tensors
from .config import LexiSafeConfig
from .losses import batch_mean, lagrange_update
from .networks import EnsembleMLP

__all__ = [
    "F_DIVERGENCES",
    "COptiDICEConfig",
    "COptiDICETrainer",
    "f_divergence",
    "optimal_correction",
    "coptidice_nu_loss",
]

#: The f-divergences: chi^2, KL and the paper's soft chi^2 (``lexi_tabular.algorithms.coptidice``).
F_DIVERGENCES = ("chi2", "kl", "softchi")


@dataclass(frozen=True)
class COptiDICEConfig:
    """COptiDICE's own hyperparameters; the shared ones come from ``LexiSafeConfig``
    (``gamma``, ``kappa``, ``critic_lr`` for ``nu``, ``actor_lr`` for the policy,
    ``lambda_lr`` and ``lambda_init`` for the multipliers, ``hidden``, ``n_layers``,
    ``n_agents``, ``seed``, ``device``, ``batch_size``)."""

    alpha: float = 0.5
    """Weight of the divergence ``D_f(d || d_D)`` in the per-step objective (OSRL's default)."""
    f_divergence: str = "softchi"
    """The f-divergence: 'softchi' (the paper's default), 'chi2' or 'kl'."""

    def __post_init__(self) -> None:
        if not (isinstance(self.alpha, (int, float)) and math.isfinite(self.alpha)
                and self.alpha > 0):  # fmt: skip
            raise ValueError(f"alpha = {self.alpha!r}: must be finite and > 0")
        if self.f_divergence not in F_DIVERGENCES:
            raise ValueError(
                f"f_divergence = {self.f_divergence!r}: must be one of {F_DIVERGENCES}"
            )


def f_divergence(w: torch.Tensor, f: str) -> torch.Tensor:
    """``f(w)`` element-wise for ``w >= 0`` (``F_DIVERGENCES``)."""
    if f == "chi2":
        return 0.5 * (w - 1.0) ** 2
    xlogx = torch.xlogy(w, w)
    if f == "kl":
        return xlogx
    if f == "softchi":
        return torch.where(w < 1.0, xlogx - w + 1.0, 0.5 * (w - 1.0) ** 2)
    raise ValueError(f"f = {f!r}: expected one of {F_DIVERGENCES}")


def optimal_correction(e: torch.Tensor, alpha: float, f: str) -> torch.Tensor:
    """``w*(e) = max(0, (f')^{-1}(e / alpha))`` element-wise: chi^2 ``relu(e/alpha + 1)``;
    KL ``exp(e/alpha - 1)``; soft chi^2 ``exp(e/alpha)`` for ``e < 0``, ``e/alpha + 1``
    else."""
    y = e / alpha
    if f == "chi2":
        return torch.relu(y + 1.0)
    if f == "kl":
        return torch.exp(y - 1.0)
    if f == "softchi":
        return torch.where(y < 0, torch.exp(y.clamp(max=0.0)), y + 1.0)
    raise ValueError(f"f = {f!r}: expected one of {F_DIVERGENCES}")


def coptidice_nu_loss(
    e: torch.Tensor,
    nu0: torch.Tensor,
    gamma: float,
    alpha: float,
    f: str,
    weight: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The dual loss per agent and the correction: ``((1 - gamma) nu0 + mean_N[w* e - alpha
    f(w*)], w*)`` for ``e`` ``(G, N)`` and ``nu0 = E_{s0}[nu(s0)]`` ``(G,)``; ``weight``: the
    row weights of a compressed batch (``losses.batch_mean``)."""
    w = optimal_correction(e, alpha, f)
    return (1.0 - gamma) * nu0 + batch_mean(w * e - alpha * f_divergence(w, f), weight), w


class COptiDICETrainer:
    """COptiDICE (module doc) for G agents.

    Args:
        config: the shared hyperparameters (``COptiDICEConfig`` lists which).
        policy: a ``CategoricalPolicy`` or ``GaussianPolicy`` with G agents.
        nu: an ``EnsembleMLP`` ``obs_dim -> 1`` with members ``(G,)``.
        options: ``COptiDICEConfig``.
        optimizer: ``optimizer(params, lr)`` builds an Adam optimiser.
        check: ``check(name, loss, step) -> float`` raises on a non-finite loss.
        n_costs: K, the number of cost columns (must equal ``len(config.kappa)``).
    """

    def __init__(
        self,
        config: LexiSafeConfig,
        policy: torch.nn.Module,
        nu: EnsembleMLP,
        *,
        options: COptiDICEConfig,
        optimizer: Callable[..., torch.optim.Optimizer],
        check: Callable[[str, torch.Tensor, int], float],
        n_costs: int,
    ):
        if n_costs != config.n_costs:
            raise ValueError(f"kappa: {config.n_costs} thresholds for {n_costs} cost column(s)")
        self.config, self.options = config, options
        self.policy, self.nu = policy, nu
        self._check = check
        self.device = next(policy.parameters()).device
        self.nu_opt = optimizer(nu.parameters(), config.critic_lr)
        self.policy_opt = optimizer(policy.parameters(), config.actor_lr)
        G = config.n_agents
        self.kappa = torch.tensor(config.kappa, device=self.device)
        self.lam = torch.full((G, n_costs), float(config.lambda_init), device=self.device)
        self.init_obs: torch.Tensor | None = None
        self.init_w: torch.Tensor | None = None
        self.step = 0

    def set_initial_states(self, obs: Any, weights: Any = None) -> None:
        """The initial states ``s0`` (``(N0, d)`` or ``(G, N0, d)``) and their weights
        (``(N0,)``, default uniform) of the ``(1 - gamma) E_{s0}[nu(s0)]`` term; e.g. every
        one-hot state with weights ``d0`` for a tabular model."""
        self.init_obs, self.init_w = initial_state_tensors(
            obs, weights, self.config.n_agents, self.device
        )

    def _nu0(self, batch: Batch, nu_s: torch.Tensor) -> torch.Tensor:
        if self.init_obs is None:
            return batch_mean(nu_s, batch.weight)
        return (self.nu(self.init_obs).squeeze(-1) * self.init_w).sum(-1)

    def advantage(self, batch: Batch, nu_s: torch.Tensor, nu_next: torch.Tensor) -> torch.Tensor:
        """``e = r - lambda . c + gamma (1 - done) nu(s') - nu(s)`` ``(G, N)``."""
        pen = torch.einsum("gnk,gk->gn", batch.cost, self.lam)
        return batch.rew - pen + self.config.gamma * batch.not_done * nu_next - nu_s

    @torch.no_grad()
    def weights(self, batch: Batch) -> torch.Tensor:
        """``w*(s, a, s')`` ``(G, N)`` at the current ``nu`` and ``lambda``."""
        nu_s = self.nu(batch.obs).squeeze(-1)
        nu_next = self.nu(batch.next_obs).squeeze(-1)
        e = self.advantage(batch, nu_s, nu_next)
        return optimal_correction(e, self.options.alpha, self.options.f_divergence)

    def update(self, batch: Batch) -> dict[str, float]:
        """One step: ``nu``, then ``lambda``, then the weighted-BC policy (module doc)."""
        cfg, opt = self.config, self.options
        G = cfg.n_agents
        nu_s = self.nu(batch.obs).squeeze(-1)
        nu_next = self.nu(batch.next_obs).squeeze(-1)
        e = self.advantage(batch, nu_s, nu_next)
        loss, w = coptidice_nu_loss(e, self._nu0(batch, nu_s), cfg.gamma, opt.alpha,
                                    opt.f_divergence, batch.weight)  # fmt: skip
        total = loss.sum()
        info = {"nu_loss": self._check("nu_loss", total, self.step) / G}
        self.nu_opt.zero_grad(set_to_none=True)
        total.backward()
        self.nu_opt.step()
        with torch.no_grad():
            w = w.detach()
            # E_D[w c] / (1 - gamma): the batch mean, or the compressed batch's weighted sum
            wn = w / w.shape[-1] if batch.weight is None else w * batch.weight
            c_hat = torch.einsum("gn,gnk->gk", wn, batch.cost) / (1.0 - cfg.gamma)
            self.lam = lagrange_update(self.lam, c_hat, self.kappa, cfg.lambda_lr)
            w_pi = self.weights(batch)
        logp = self.policy.log_prob(batch.obs, batch.act)
        pol = -batch_mean(w_pi * logp, batch.weight).sum()
        info["policy_loss"] = self._check("policy_loss", pol, self.step) / G
        self.policy_opt.zero_grad(set_to_none=True)
        pol.backward()
        self.policy_opt.step()
        info["w_mean"] = float(batch_mean(w, batch.weight).mean())
        info["divergence"] = float(
            batch_mean(f_divergence(w, opt.f_divergence), batch.weight).mean()
        )
        for k in range(self.lam.shape[1]):
            info[f"lambda{k}"] = float(self.lam[:, k].mean())
            info[f"c_tilde{k}"] = float(c_hat[:, k].mean())
        self.step += 1
        return info

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume bit-for-bit."""
        return {
            "policy": self.policy.state_dict(),
            "nu": self.nu.state_dict(),
            "nu_opt": self.nu_opt.state_dict(),
            "policy_opt": self.policy_opt.state_dict(),
            "lam": self.lam.clone(),
            "init_obs": None if self.init_obs is None else self.init_obs.clone(),
            "init_w": None if self.init_w is None else self.init_w.clone(),
            "step": self.step,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what ``state_dict`` returned."""
        self.policy.load_state_dict(state["policy"])
        self.nu.load_state_dict(state["nu"])
        self.nu_opt.load_state_dict(state["nu_opt"])
        self.policy_opt.load_state_dict(state["policy_opt"])
        self.lam = state["lam"].to(self.device, copy=True)
        for key in ("init_obs", "init_w"):
            val = state.get(key)
            setattr(self, key, None if val is None else val.to(self.device, copy=True))
        self.step = int(state["step"])
