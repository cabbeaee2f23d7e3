"""Networks: stacked-parameter ensemble MLPs, the critics, and the two policy families.

An ensemble holds one parameter tensor per layer of shape ``(*members, in, out)``; a forward
pass is one batched ``bmm`` per layer over all members (the bias added in place on its
output), never a Python loop over members. Critics stack the reward and all K costs (and the twin
copies, and the B agents) as members; the policy stacks the B agents.
"""

from __future__ import annotations

import math

import torch
from torch import nn

__all__ = [
    "EnsembleLinear",
    "EnsembleMLP",
    "Critics",
    "CategoricalPolicy",
    "GaussianPolicy",
    "soft_update",
]


class EnsembleLinear(nn.Module):
    """``y = x @ W + b`` for a stack of ``members`` independent linear maps.

    ``x`` has shape broadcastable to ``(*members, N, in_dim)``; the output is
    ``(*members, N, out_dim)``. Initialised as ``nn.Linear`` (uniform on ``±1/sqrt(in_dim)``)
    from the given ``torch.Generator``.
    """

    def __init__(
        self, in_dim: int, out_dim: int, members: tuple[int, ...], generator: torch.Generator
    ):
        super().__init__()
        bound = 1.0 / math.sqrt(in_dim)
        w = (torch.rand((*members, in_dim, out_dim), generator=generator) * 2 - 1) * bound
        b = (torch.rand((*members, out_dim), generator=generator) * 2 - 1) * bound
        self.weight = nn.Parameter(w)
        self.bias = nn.Parameter(b)
        self.members = tuple(members)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """One ``bmm`` over the flattened members, then the bias added in place on its
        output (see ``EnsembleMLP.forward`` for why not ``baddbmm``); an input shared by
        several members (a broadcast axis of size 1) is expanded, not copied."""
        *_, n_in, n_out = self.weight.shape
        lead = torch.broadcast_shapes(x.shape[:-2], self.members)
        x3 = x.expand(*lead, *x.shape[-2:]).reshape(-1, x.shape[-2], n_in)
        w3 = self.weight.expand(*lead, n_in, n_out).reshape(-1, n_in, n_out)
        b3 = self.bias.expand(*lead, n_out).reshape(-1, 1, n_out)
        return torch.bmm(x3, w3).add_(b3).reshape(*lead, x.shape[-2], n_out)


class EnsembleMLP(nn.Module):
    """An MLP (ReLU hidden layers) for each member of a stack, evaluated in one pass."""

    def __init__(
        self,
        in_dim: int,
        out_dim: int,
        hidden: int,
        n_layers: int,
        members: tuple[int, ...],
        generator: torch.Generator,
    ):
        super().__init__()
        dims = [in_dim] + [hidden] * n_layers + [out_dim]
        self.layers = nn.ModuleList(
            EnsembleLinear(dims[i], dims[i + 1], members, generator) for i in range(len(dims) - 1)
        )
        self.members = tuple(members)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x`` broadcastable to ``(*members, N, in_dim)`` -> ``(*members, N, out_dim)``.

        Runs on the flattened member axis throughout: one ``expand`` of a shared input, then
        per layer one ``bmm``, the bias added in place on its (fresh, non-view) output and an
        in-place ReLU, so autograd keeps no extra copies; one reshape at the end.

        Why ``bmm`` + in-place bias and not ``baddbmm(bias, ...)``: ``baddbmm`` first copies
        the broadcast bias into its freshly allocated output (a cold-memory write of the
        whole activation) and the gemm then reads it back; the in-place add runs on the
        gemm's output. Measured 4-11% off a whole training step at batch 2048 (1 and 2
        threads; ``lexi_deep/BENCHMARKS.md``); bit-for-bit the same result at hidden 128 (one
        rounding of ``sum + bias`` either way; at larger widths MKL's k-blocking may add the
        bias at a different point of the sum, a rounding-level difference)."""
        lead = torch.broadcast_shapes(x.shape[:-2], self.members)
        n = x.shape[-2]
        h = x.expand(*lead, *x.shape[-2:]).reshape(-1, n, x.shape[-1])
        last = len(self.layers) - 1
        for i, layer in enumerate(self.layers):
            w, b = layer.weight, layer.bias
            if tuple(lead) != self.members:
                w, b = w.expand(*lead, *w.shape[-2:]), b.expand(*lead, b.shape[-1])
            h = torch.bmm(h, w.reshape(-1, *w.shape[-2:])).add_(b.reshape(-1, 1, b.shape[-1]))
            if i < last:
                h = torch.relu_(h)  # in place: bmm's and add's backward need not its output
        return h.reshape(*lead, n, h.shape[-1])

    def member(self, index: tuple[int, ...]) -> nn.Sequential:
        """A plain ``nn.Sequential`` copy of one member (for tests and export)."""
        mods: list[nn.Module] = []
        for i, layer in enumerate(self.layers):
            w = layer.weight[index].detach()
            lin = nn.Linear(w.shape[0], w.shape[1])
            with torch.no_grad():
                lin.weight.copy_(w.T)
                lin.bias.copy_(layer.bias[index].detach())
            mods.append(lin)
            if i < len(self.layers) - 1:
                mods.append(nn.ReLU())
        return nn.Sequential(*mods)


@torch.no_grad()
def soft_update(target: nn.Module, online: nn.Module, tau: float) -> None:
    """Polyak averaging ``target <- (1 - tau) target + tau online``, in place."""
    t = [p for p in target.parameters()]
    o = [p for p in online.parameters()]
    torch._foreach_lerp_(t, o, tau)


class Critics(nn.Module):
    """The IQL critics of all M objectives (reward first, then the costs) for G agents.

    ``q``: members ``(G, T, M)`` (``T = 2`` with twin critics); for discrete actions it maps a
    state to the A action values, for continuous ones ``(s, a)`` to one value.
    ``v``: members ``(G, M)``, a state to one value. ``q_target``: a slowly tracking copy of ``q``.
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        discrete: bool,
        n_objectives: int,
        *,
        hidden: int,
        n_layers: int,
        twin: bool,
        n_agents: int,
        generator: torch.Generator,
    ):
        super().__init__()
        self.discrete = bool(discrete)
        self.n_objectives = int(n_objectives)
        self.n_twin = 2 if twin else 1
        self.n_agents = int(n_agents)
        q_in = obs_dim if discrete else obs_dim + action_dim
        q_out = action_dim if discrete else 1
        self.q = EnsembleMLP(
            q_in, q_out, hidden, n_layers, (n_agents, self.n_twin, n_objectives), generator
        )
        self.v = EnsembleMLP(obs_dim, 1, hidden, n_layers, (n_agents, n_objectives), generator)
        self.q_target = EnsembleMLP(
            q_in, q_out, hidden, n_layers, (n_agents, self.n_twin, n_objectives), generator
        )
        self.q_target.load_state_dict(self.q.state_dict())
        self.q_target.requires_grad_(False)

    def q_values(
        self, obs: torch.Tensor, act: torch.Tensor, *, target: bool = False
    ) -> torch.Tensor:
        """``Q(s, a)`` at the given actions: obs ``(G, N, d)`` -> ``(G, T, M, N)``."""
        net = self.q_target if target else self.q
        if self.discrete:
            out = net(obs[:, None, None])  # (G, T, M, N, A)
            idx = act.long()[:, None, None, :, None].expand(*out.shape[:-1], 1)
            return out.gather(-1, idx).squeeze(-1)
        x = torch.cat([obs, act], dim=-1)[:, None, None]
        return net(x).squeeze(-1)

    def values(self, obs: torch.Tensor) -> torch.Tensor:
        """``V(s)``: obs ``(G, N, d)`` -> ``(G, M, N)``."""
        return self.v(obs[:, None]).squeeze(-1)


class CategoricalPolicy(nn.Module):
    """pi(a|s) = softmax(logits(s)) over A discrete actions, one MLP per agent."""

    discrete = True

    def __init__(
        self,
        obs_dim: int,
        n_actions: int,
        *,
        hidden: int,
        n_layers: int,
        n_agents: int,
        generator: torch.Generator,
    ):
        super().__init__()
        self.net = EnsembleMLP(obs_dim, n_actions, hidden, n_layers, (n_agents,), generator)

    def log_prob(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """``log pi(a|s)``: obs ``(G, N, d)``, act ``(G, N)`` integer -> ``(G, N)``."""
        logp = torch.log_softmax(self.net(obs), dim=-1)
        return logp.gather(-1, act.long().unsqueeze(-1)).squeeze(-1)

    def probs(self, obs: torch.Tensor) -> torch.Tensor:
        """Action probabilities ``(G, N, A)``."""
        return torch.softmax(self.net(obs), dim=-1)


class GaussianPolicy(nn.Module):
    """pi(a|s) = Normal(max_action * tanh(mu(s)), exp(log_std)), log_std a learned vector per
    agent clamped to ``[log_std_min, log_std_max]`` (CORL's IQL ``GaussianPolicy``)."""

    discrete = False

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
        log_std_min: float = -20.0,
        log_std_max: float = 2.0,
    ):
        super().__init__()
        self.net = EnsembleMLP(obs_dim, action_dim, hidden, n_layers, (n_agents,), generator)
        self.log_std = nn.Parameter(torch.zeros(n_agents, 1, action_dim))
        self.max_action = float(max_action)
        self.log_std_min = float(log_std_min)
        self.log_std_max = float(log_std_max)

    def mean_std(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean ``(G, N, a)`` and standard deviation ``(G, 1, a)``."""
        mean = self.max_action * torch.tanh(self.net(obs))
        std = self.log_std.clamp(self.log_std_min, self.log_std_max).exp()
        return mean, std

    def log_prob(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """``log pi(a|s)`` summed over action dimensions: ``(G, N)``."""
        mean, std = self.mean_std(obs)
        return torch.distributions.Normal(mean, std).log_prob(act).sum(-1)

    def act(
        self,
        obs: torch.Tensor,
        *,
        deterministic: bool = True,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """An action ``(G, N, a)`` clipped to ``[-max_action, max_action]``."""
        mean, std = self.mean_std(obs)
        if deterministic:
            return mean
        noise = torch.randn(mean.shape, generator=generator)
        return (mean + std * noise).clamp(-self.max_action, self.max_action)
