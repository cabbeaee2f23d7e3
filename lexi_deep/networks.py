"""Networks: stacked-parameter ensemble MLPs, the critics, and the two policy families.

An ensemble holds one parameter tensor per layer of shape ``(*members, in, out)``; a forward
pass is one batched ``bmm`` per layer over a block of members (the bias added in place on its
output), never a Python loop over single members. Critics stack the reward and all K costs (and
the twin copies, and the B agents) as members; the policy stacks the B agents.

The MLP's forward and backward are written out by hand (``_EnsembleMLPFunction``) rather than
left to autograd, for speed on CPU (``lexi_deep/BENCHMARKS.md``, third round):

* members are processed in blocks whose activations fit in the L2 caches
  (``ACTIVATION_BLOCK_BYTES``), all layers of one block before the next, in the forward and
  in the backward (last block first), so a layer reads its input while it is still in cache;
* a one-unit output layer (every critic of a continuous task) takes its input gradient as a
  broadcast product ``g * w^T`` instead of a rank-1 ``bmm`` (which MKL ran at 3 GFLOP/s), and
  its weight gradient as ``g^T h`` rather than ``h^T g`` (the same dot products; 15 vs 76 us
  for two members at batch 2048);
* the ReLU backward writes into the incoming gradient instead of a fresh tensor.

The arithmetic is autograd's up to the order of a few sums (the same products, the same
``threshold_backward``; a one-unit layer's weight gradient and the bias gradients of a block
may round differently in the last bits): ``tests/test_deep_units.py`` compares every gradient
with autograd through the plain formula, and ``torch.autograd.gradcheck`` checks it in
float64.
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
    "ACTIVATION_BLOCK_BYTES",
]

_LOG_SQRT_2PI = math.log(math.sqrt(2 * math.pi))

ACTIVATION_BLOCK_BYTES = 2 * 2**20
"""Members are run in blocks whose widest activation takes at most this many bytes (and at
least one member per block). The project's machine has a 2 MiB L2 cache per core; with two
threads each core holds half of a block's rows, so a layer's 2 MiB input and output fit in
the two L2 caches together. ``python benchmarks/deep.py --diagnostics`` (part (d)) compares
1, 2 and 4 MiB step for step; ``lexi_deep/BENCHMARKS.md`` has the figures."""


def _broadcast(a: tuple[int, ...], b: tuple[int, ...]) -> tuple[int, ...]:
    """``torch.broadcast_shapes(a, b)`` without its Python-reference overhead (about 40 us a
    call, a dozen calls a training step)."""
    a, b = tuple(a), tuple(b)
    if a == b:
        return a
    n = max(len(a), len(b))
    a, b = (1,) * (n - len(a)) + a, (1,) * (n - len(b)) + b
    out = []
    for x, y in zip(a, b, strict=True):
        if x != y and 1 not in (x, y):
            raise RuntimeError(f"shapes {a} and {b} are not broadcastable")
        out.append(y if x == 1 else x)
    return tuple(out)


def _member_blocks(
    m: int, n: int, width: int, itemsize: int, blocked: bool = True
) -> list[tuple[int, int]]:
    """``[start, stop)`` ranges over ``m`` members, each block's ``n x width`` activations
    within ``ACTIVATION_BLOCK_BYTES``; one block of all members when not ``blocked`` (off
    the CPU, where the cache blocking has nothing to fit and one large ``bmm`` is best)."""
    if not blocked:
        return [(0, m)]
    per = max(1, ACTIVATION_BLOCK_BYTES // max(1, n * width * itemsize))
    return [(a, min(m, a + per)) for a in range(0, m, per)]


def _blocked_forward(x: torch.Tensor, ws, bs, keep: bool):
    """The MLP on ``x`` ``(m, N, d)``, member block by member block:
    ``(out, hs, blocks)``. With ``keep`` the post-ReLU activations are kept in ``hs``,
    block-major (the hidden activations of block 0, then of block 1, ...), one tensor per
    block and hidden layer; without it ``hs`` is empty and each block's activations are
    freed as it goes (the no-autograd forward)."""
    m, n = x.shape[0], x.shape[1]
    out = x.new_empty(m, n, ws[-1].shape[-1])
    blocks = _member_blocks(
        m, n, max(w.shape[-1] for w in ws), x.element_size(), x.device.type == "cpu"
    )
    hs = []
    for a, b in blocks:
        h = x[a:b]
        for w, bias in zip(ws[:-1], bs[:-1], strict=True):
            h = torch.bmm(h, w[a:b]).add_(bias[a:b].unsqueeze(1)).relu_()
            if keep:
                hs.append(h)
        torch.bmm(h, ws[-1][a:b], out=out[a:b]).add_(bs[-1][a:b].unsqueeze(1))
    return out, hs, blocks


class _EnsembleMLPFunction(torch.autograd.Function):
    """``relu(... relu(x W_1 + b_1) ...) W_L + b_L`` per member, forward and backward by hand.

    Inputs: ``x`` ``(m, N, d)`` (may be an expanded view), then ``W_1, b_1, ..., W_L, b_L``
    with ``W_i`` ``(m, d_i, d_{i+1})`` and ``b_i`` ``(m, d_{i+1})``. Saves the post-ReLU
    activations (the ReLU mask is ``h > 0``, as autograd's own ``relu_`` backward uses it),
    one tensor per block and hidden layer: separate allocations let the allocator hand out
    recently freed (cached) memory, which measured 1.5% (B = 1) and 5% (B = 16) off a step
    against one buffer per layer for all blocks (bit-for-bit the same parameters).
    """

    @staticmethod
    def forward(ctx, x: torch.Tensor, *params: torch.Tensor) -> torch.Tensor:
        ws, bs = params[0::2], params[1::2]
        out, hs, blocks = _blocked_forward(x, ws, bs, keep=True)
        ctx.save_for_backward(x, *hs, *ws)
        ctx.blocks = blocks
        ctx.n_layers = len(ws)
        return out

    @staticmethod
    def _relu_backward(g: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        """``g * (h > 0)``, written into ``g`` (autograd's ``relu_`` backward, in place)."""
        return torch.ops.aten.threshold_backward.grad_input(g, h, 0, grad_input=g)

    @staticmethod
    def backward(ctx, g_out: torch.Tensor):
        # A first-order backward only. ``once_differentiable`` would raise only when the
        # incoming gradient requires grad; ``create_graph=True`` on a plain loss would get a
        # silently detached gradient instead (an input-gradient penalty would add nothing).
        if torch.is_grad_enabled():
            raise RuntimeError(
                "EnsembleMLP: double backward (create_graph=True) is not supported by the "
                "hand-written backward"
            )
        saved, L, blocks = ctx.saved_tensors, ctx.n_layers, ctx.blocks
        x, ws = saved[0], saved[len(saved) - L :]
        gws = [torch.empty_like(w) for w in ws]
        gbs = [w.new_empty(w.shape[0], w.shape[-1]) for w in ws]
        gx = x.new_empty(x.shape) if ctx.needs_input_grad[0] else None
        g_out = g_out.contiguous()
        for k in reversed(range(len(blocks))):  # the last block forward: likeliest in cache
            a, b = blocks[k]
            hs = saved[1 + k * (L - 1) : 1 + (k + 1) * (L - 1)]
            g = g_out[a:b]
            for i in reversed(range(L)):
                inp = x[a:b] if i == 0 else hs[i - 1]
                torch.sum(g, 1, out=gbs[i][a:b])
                if g.shape[-1] == 1:  # gemv: g^T h, into W's gradient seen as (1, d_in)
                    torch.bmm(g.transpose(1, 2), inp, out=gws[i][a:b].transpose(1, 2))
                else:
                    torch.bmm(inp.transpose(1, 2), g, out=gws[i][a:b])
                if i == 0:
                    if gx is not None:
                        torch.bmm(g, ws[0][a:b].transpose(1, 2), out=gx[a:b])
                    break
                if g.shape[-1] == 1:  # rank one: a broadcast product, not a gemm
                    gi = g * ws[i][a:b].transpose(1, 2)
                else:
                    gi = torch.bmm(g, ws[i][a:b].transpose(1, 2))
                g = ctx._forward_cls._relu_backward(gi, hs[i - 1])
        grads: list[torch.Tensor | None] = [gx]
        for gw, gb in zip(gws, gbs, strict=True):
            grads += [gw, gb]
        return tuple(grads)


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
        lead = _broadcast(x.shape[:-2], self.members)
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

        Runs on the flattened member axis throughout: one ``expand`` of a shared input (a
        view, not a copy), then ``_EnsembleMLPFunction`` when a gradient is needed and the
        same blocked forward without saved activations otherwise; one reshape at the end.
        Per layer and block: one ``bmm`` and the bias added in place on its output (not
        ``baddbmm``, which first copies the broadcast bias into its output; compared in
        ``lexi_deep/BENCHMARKS.md``), then an in-place ReLU."""
        lead = _broadcast(x.shape[:-2], self.members)
        n = x.shape[-2]
        h = x.expand(*lead, *x.shape[-2:]).reshape(-1, n, x.shape[-1])
        ws, bs = [], []
        for layer in self.layers:
            w, b = layer.weight, layer.bias
            if lead != self.members:
                w, b = w.expand(*lead, *w.shape[-2:]), b.expand(*lead, b.shape[-1])
            if w.dim() != 3:  # one member axis already: no view (and no autograd node)
                w, b = w.reshape(-1, *w.shape[-2:]), b.reshape(-1, b.shape[-1])
            ws.append(w)
            bs.append(b)
        if torch.is_grad_enabled() and any(t.requires_grad for t in (h, *ws, *bs)):
            params = [t for pair in zip(ws, bs, strict=True) for t in pair]
            out = _EnsembleMLPFunction.apply(h, *params)
        else:
            out, _, _ = _blocked_forward(h, ws, bs, keep=False)
        return out.reshape(*lead, n, out.shape[-1])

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
        """``log pi(a|s)`` summed over action dimensions: ``(G, N)``.

        The expression of ``torch.distributions.Normal.log_prob``, written out: building the
        distribution object validates its arguments with several extra tensor passes per call
        (``lexi_deep/BENCHMARKS.md``); the values are the same bits
        (``tests/test_deep_units.py``)."""
        mean, std = self.mean_std(obs)
        var = std**2
        return (-((act - mean) ** 2) / (2 * var) - std.log() - _LOG_SQRT_2PI).sum(-1)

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
        # drawn on the generator's device (the CPU for a default torch.Generator), then moved
        noise = torch.randn(mean.shape, generator=generator).to(mean.device)
        return (mean + std * noise).clamp(-self.max_action, self.max_action)
