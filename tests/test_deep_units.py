"""Unit tests of lexi_deep: config, losses (hand computations), ensembles, policies, buffer."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch.autograd.function import once_differentiable

import lexi_deep
from lexi_deep import (
    CategoricalPolicy,
    Critics,
    EnsembleMLP,
    GaussianPolicy,
    LexiSafeConfig,
    ReplayBuffer,
    awr_loss,
    build_trainer,
    cost_phase_policy_loss,
    episodic_to_value_threshold,
    expectile_loss,
    lagrange_update,
    networks,
    reward_phase_policy_loss,
    safe_trajectory_mask,
    smooth_cost_estimate,
    soft_update,
    td_loss,
)

torch.set_num_threads(1)


# ------------------------------------------------------------------------------ config
def test_config_defaults_are_the_papers_table():
    c = LexiSafeConfig()
    assert (c.batch_size, c.gamma, c.beta_c, c.beta_r) == (2048, 0.995, 1.0, 1.0)
    assert (c.xi_reward, c.xi_cost, c.hidden, c.tau) == (0.7, 0.7, 128, 0.005)
    assert (c.actor_lr, c.critic_lr, c.lambda_lr) == (3e-4, 3e-5, 1e-4)
    assert c.variant == "intended" and c.schedule == "interleaved"


@pytest.mark.parametrize(
    "field,value",
    [
        ("batch_size", 0),
        ("gamma", 1.0),
        ("gamma", -0.1),
        ("beta_c", -1.0),
        ("beta_r", math.nan),
        ("xi_reward", 1.0),
        ("xi_cost", 0.0),
        ("actor_lr", 0.0),
        ("critic_lr", -1.0),
        ("lambda_lr", -1e-3),
        ("hidden", 0),
        ("n_layers", 0),
        ("tau", 0.0),
        ("tau", 1.5),
        ("kappa", (math.nan,)),
        ("cost_order", (0, 0)),
        ("alpha", 0.0),
        ("alpha", 1.1),
        ("lambda_init", -1.0),
        ("schedule", "random"),
        ("phase_steps", 0),
        ("phase_min_steps", -1),
        ("exp_clip", 0.0),
        ("variant", "guess"),
        ("log_std_min", 5.0),
        ("n_agents", 0),
        ("seed", -1),
    ],
)
def test_config_rejects_out_of_range(field, value):
    with pytest.raises(ValueError, match=field):
        LexiSafeConfig(**{field: value})


def test_config_fields_have_docstrings():
    import ast
    import inspect

    src = inspect.getsource(LexiSafeConfig)
    tree = ast.parse(src).body[0]
    documented = set()
    for a, b in zip(tree.body, tree.body[1:], strict=False):
        if (
            isinstance(a, ast.AnnAssign)
            and isinstance(b, ast.Expr)
            and isinstance(b.value, ast.Constant)
        ):
            documented.add(a.target.id)
    assert documented == set(LexiSafeConfig.field_names())


def test_episodic_threshold_rule():
    # gamma -> per-step spread: kappa/H each step, discounted geometric sum over H steps.
    assert episodic_to_value_threshold(10.0, 10, 0.5) == pytest.approx(1.0 * (1 - 0.5**10) / 0.5)
    assert episodic_to_value_threshold(20.0, 1000, 0.0) == pytest.approx(0.02)
    with pytest.raises(ValueError):
        episodic_to_value_threshold(1.0, 0, 0.9)


# ------------------------------------------------------------------------------ losses
def test_expectile_loss_hand_values():
    u = torch.tensor([-2.0, 1.0, 0.0, 3.0])
    got = expectile_loss(u, 0.7)
    assert torch.allclose(got, torch.tensor([0.3 * 4, 0.7 * 1, 0.0, 0.7 * 9]))
    # xi = 1/2 is half the squared error; negative control: xi=0.7 is not symmetric
    assert torch.allclose(expectile_loss(u, 0.5), 0.5 * u**2)
    assert not torch.allclose(expectile_loss(-u, 0.7), expectile_loss(u, 0.7))


def test_td_loss_hand_value():
    q = torch.tensor([1.0, 2.0], requires_grad=True)
    out = td_loss(
        q, torch.tensor([1.0, 0.0]), torch.tensor([2.0, 4.0]), torch.tensor([1.0, 0.0]), 0.5
    )
    # targets 1 + 0.5*2 = 2 (bootstraps), 0 (terminal)
    assert torch.allclose(out, torch.tensor([1.0, 4.0]))
    out.sum().backward()
    assert torch.allclose(q.grad, torch.tensor([-2.0, 4.0]))  # target detached


def test_awr_loss_hand_value_and_clip():
    logp = torch.tensor([-1.0, -2.0])
    assert awr_loss(logp, torch.tensor([0.0, math.log(2.0)]), 100.0).item() == pytest.approx(2.5)
    assert awr_loss(torch.tensor([-1.0]), torch.tensor([10.0]), 3.0).item() == pytest.approx(3.0)


def test_cost_phase_loss_hand_value_same_in_both_variants():
    logp = torch.tensor([-1.0, -0.5])
    adv = torch.tensor([1.0, -1.0])
    want = -(math.exp(-2.0) * -1.0 + math.exp(2.0) * -0.5) / 2
    for v in ("printed", "intended"):
        assert cost_phase_policy_loss(
            logp, adv, 2.0, clip=100.0, variant=v
        ).item() == pytest.approx(want, rel=1e-6)
    # Lagrange term of higher-priority costs: exponent - lam_i A_i
    lam = torch.tensor([0.5])
    adv_prev = torch.tensor([[2.0, 0.0]])
    want2 = -(math.exp(-2.0 - 1.0) * -1.0 + math.exp(2.0) * -0.5) / 2
    got = cost_phase_policy_loss(logp, adv, 2.0, clip=100.0, lam_prev=lam, adv_prev=adv_prev)
    assert got.item() == pytest.approx(want2, rel=1e-6)


def test_reward_phase_loss_hand_value_and_printed_sign():
    logp = torch.tensor([-1.0, -2.0])
    adv_r = torch.tensor([0.5, 0.0])
    adv_c = torch.tensor([[1.0, -1.0]])
    lam = torch.tensor([0.25])
    w = [math.exp(2 * 0.5 - 0.25), math.exp(0.25)]  # exp(beta_r A^r - lam A^c), beta_r = 2
    want = -(w[0] * -1.0 + w[1] * -2.0) / 2
    got = reward_phase_policy_loss(logp, adv_r, adv_c, lam, 2.0, clip=100.0)
    assert got.item() == pytest.approx(want, rel=1e-6)
    printed = reward_phase_policy_loss(logp, adv_r, adv_c, lam, 2.0, clip=100.0, variant="printed")
    assert printed.item() == pytest.approx(-want, rel=1e-6)


def test_printed_reward_loss_pushes_probability_away_from_the_best_action():
    """One gradient step on a 2-action softmax: 'intended' raises pi(best), 'printed' lowers
    it (the sign issue of the loss after eq_11)."""
    act = torch.tensor([0, 1])
    adv_r = torch.tensor([1.0, -1.0])  # action 0 is better
    adv_c = torch.zeros(1, 2)
    lam = torch.zeros(1)
    moved = {}
    for v in ("intended", "printed"):
        theta = torch.zeros(2, requires_grad=True)
        logp = torch.log_softmax(theta, 0)[act]
        reward_phase_policy_loss(logp, adv_r, adv_c, lam, 1.0, clip=100.0, variant=v).backward()
        with torch.no_grad():
            moved[v] = torch.softmax(theta - 0.1 * theta.grad, 0)[0].item() - 0.5
    assert moved["intended"] > 0 > moved["printed"]


def test_lagrange_update_and_smoothing():
    lam = torch.tensor([0.0, 1.0])
    got = lagrange_update(lam, torch.tensor([3.0, 0.0]), torch.tensor([1.0, 5.0]), 0.1)
    assert torch.allclose(got, torch.tensor([0.2, 0.5]))
    got = lagrange_update(lam, torch.tensor([0.0, 0.0]), torch.tensor([1.0, 50.0]), 0.1)
    assert torch.allclose(got, torch.tensor([0.0, 0.0]))  # projected onto lambda >= 0
    s = smooth_cost_estimate(torch.tensor([1.0]), torch.tensor([3.0]), 0.25)
    assert s.item() == pytest.approx(1.5)


# ------------------------------------------------------------------------------ networks
def test_ensemble_forward_equals_each_member_forward():
    g = torch.Generator().manual_seed(0)
    net = EnsembleMLP(5, 3, 7, 2, (2, 3), g)
    x = torch.randn(2, 3, 11, 5, generator=g)
    out = net(x)
    assert out.shape == (2, 3, 11, 3)
    for i in range(2):
        for j in range(3):
            ref = net.member((i, j))(x[i, j])
            assert torch.allclose(out[i, j], ref, atol=1e-6)
    # broadcast input: one x for all members
    out_b = net(x[:1, :1].expand(2, 3, -1, -1))
    assert torch.allclose(net(x[:1, :1]), out_b, atol=1e-6)
    # negative control: members differ
    assert not torch.allclose(out[0, 0], out[1, 2])


def test_critics_gather_and_twin_shapes():
    g = torch.Generator().manual_seed(1)
    crit = Critics(4, 3, True, 3, hidden=8, n_layers=1, twin=True, n_agents=2, generator=g)
    obs = torch.randn(2, 6, 4, generator=g)
    act = torch.randint(0, 3, (2, 6), generator=g)
    q = crit.q_values(obs, act)
    assert q.shape == (2, 2, 3, 6)
    full = crit.q(obs[:, None, None])
    for n in range(6):
        assert torch.allclose(q[1, 0, 2, n], full[1, 0, 2, n, act[1, n]])
    assert crit.values(obs).shape == (2, 3, 6)
    assert torch.equal(crit.q_values(obs, act, target=True), q)  # target starts as a copy
    cont = Critics(4, 2, False, 2, hidden=8, n_layers=1, twin=False, n_agents=1, generator=g)
    assert cont.q_values(obs[:1], torch.randn(1, 6, 2)).shape == (1, 1, 2, 6)


def test_soft_update_is_polyak():
    g = torch.Generator().manual_seed(2)
    a, b = EnsembleMLP(2, 1, 3, 1, (1,), g), EnsembleMLP(2, 1, 3, 1, (1,), g)
    wa, wb = a.layers[0].weight.clone(), b.layers[0].weight.clone()
    soft_update(a, b, 0.25)
    assert torch.allclose(a.layers[0].weight, 0.75 * wa + 0.25 * wb)


def test_policies_normalised_and_clamped():
    g = torch.Generator().manual_seed(3)
    pol = CategoricalPolicy(4, 3, hidden=8, n_layers=1, n_agents=2, generator=g)
    obs = torch.randn(2, 5, 4, generator=g)
    lp = torch.stack([pol.log_prob(obs, torch.full((2, 5), a)) for a in range(3)], -1)
    assert torch.allclose(lp.exp().sum(-1), torch.ones(2, 5), atol=1e-6)
    gp = GaussianPolicy(
        4,
        2,
        hidden=8,
        n_layers=1,
        n_agents=1,
        generator=g,
        max_action=2.0,
        log_std_min=-1.0,
        log_std_max=0.5,
    )
    with torch.no_grad():
        gp.log_std.fill_(5.0)
    mean, std = gp.mean_std(obs[:1])
    assert mean.abs().max() <= 2.0 and torch.allclose(std, torch.tensor(math.exp(0.5)))
    a = torch.zeros(1, 5, 2)
    ref = torch.distributions.Normal(mean, std).log_prob(a).sum(-1)
    assert torch.allclose(gp.log_prob(obs[:1], a), ref)


def test_gaussian_log_prob_is_torch_distributions_normal_bit_for_bit():
    """The written-out log-density equals ``Normal(mean, std).log_prob`` in every bit, and its
    gradients agree to float32 rounding (``Normal`` expands std before the log, so the sum
    over the batch in the log-std gradient runs in another order); negative control: another
    std gives other values."""
    g = torch.Generator().manual_seed(4)
    gp = GaussianPolicy(5, 3, hidden=16, n_layers=2, n_agents=2, generator=g, max_action=1.5)
    with torch.no_grad():
        gp.log_std.copy_(torch.randn(gp.log_std.shape, generator=g) * 0.5)
    obs = torch.randn(2, 64, 5, generator=g)
    act = torch.randn(2, 64, 3, generator=g).clamp(-1.5, 1.5)
    mean, std = gp.mean_std(obs)
    ref = torch.distributions.Normal(mean, std).log_prob(act).sum(-1)
    got = gp.log_prob(obs, act)
    assert torch.equal(got, ref)
    params = list(gp.parameters())
    g_got = torch.autograd.grad(got.sum(), params)
    g_ref = torch.autograd.grad(ref.sum(), params)
    for a, b in zip(g_got, g_ref, strict=True):
        assert torch.allclose(a, b, rtol=1e-5, atol=1e-6)
    other = torch.distributions.Normal(mean, std * 1.01).log_prob(act).sum(-1)
    assert not torch.allclose(got, other, atol=1e-4)


# ------------------------------------------------------------------------------ buffer
def _toy_dataset(N=40, S=4, A=2, K=2, seed=0):
    rng = np.random.default_rng(seed)
    s, a, s2 = rng.integers(0, S, N), rng.integers(0, A, N), rng.integers(0, S, N)
    term = np.zeros(N, bool)
    term[19] = True
    to = np.zeros(N, bool)
    to[-1] = True
    costs = rng.random((N, K))
    return {
        "observations": np.eye(S)[s],
        "actions": a,
        "rewards": rng.random(N),
        "costs": costs,
        "next_observations": np.eye(S)[s2],
        "terminals": term,
        "timeouts": to,
        "states": s,
        "next_states": s2,
    }


def test_buffer_one_hot_float32_and_seeded_sampling():
    ds = _toy_dataset()
    buf = ReplayBuffer(ds, n_states=6)
    assert buf.obs.dtype == torch.float32 and buf.obs.shape == (40, 6)
    assert torch.equal(buf.obs.argmax(1), torch.as_tensor(ds["states"]))
    assert buf.not_done[19] == 0 and buf.not_done[39] == 1  # timeouts still bootstrap
    b1 = buf.sample(8, torch.Generator().manual_seed(5), n_agents=3)
    b2 = buf.sample(8, torch.Generator().manual_seed(5), n_agents=3)
    assert b1.obs.shape == (3, 8, 6) and b1.cost.shape == (3, 8, 2)
    assert all(x is y is None or torch.equal(x, y) for x, y in zip(b1, b2, strict=True))
    b3 = buf.sample(8, torch.Generator().manual_seed(6), n_agents=3)
    assert not torch.equal(b1.act, b3.act)
    feats = np.arange(12, dtype=float).reshape(6, 2)
    assert ReplayBuffer(ds, n_states=6, features=feats).obs.shape == (40, 2)
    one = dict(ds, costs=ds["costs"][:, 0])
    assert ReplayBuffer(one).cost.shape == (40, 1)


def test_buffer_rejects_bad_data():
    ds = _toy_dataset()
    with pytest.raises(ValueError, match="rewards"):
        ReplayBuffer(dict(ds, rewards=ds["rewards"][:-1]))
    bad = dict(ds, costs=ds["costs"].copy())
    bad["costs"][3, 1] = np.nan
    with pytest.raises(ValueError, match="costs"):
        ReplayBuffer(bad)


def test_safe_trajectory_mask():
    ds = _toy_dataset()
    tot = [ds["costs"][:20].sum(0), ds["costs"][20:].sum(0)]
    kap = np.maximum(tot[0], tot[1]) - 1e-9
    kap[0] = tot[0][0] + 1e-9  # first trajectory fits in cost 0
    m = safe_trajectory_mask(ds, [1e9, 1e9])
    assert m.all()
    m = safe_trajectory_mask(ds, [tot[0][0] + 1e-9, tot[0][1] + 1e-9])
    want_first = True
    want_second = bool((tot[1] <= tot[0] + 1e-9).all())
    assert m[:20].all() == want_first and m[20:].all() == want_second


def test_public_names_have_docstrings():
    for name in lexi_deep.__all__:
        obj = getattr(lexi_deep, name)
        if callable(obj):
            assert obj.__doc__, name


def _legacy_mlp(net, x):
    """The ensemble forward as first written: broadcast matmul, bias add, ReLU."""
    for i, layer in enumerate(net.layers):
        x = torch.matmul(x, layer.weight) + layer.bias.unsqueeze(-2)
        if i < len(net.layers) - 1:
            x = torch.relu(x)
    return x


@pytest.mark.parametrize(
    "members, x_lead", [((2, 2, 3), (2, 1, 1)), ((3,), (3,)), ((1,), (4,)), ((2, 3), ())]
)
def test_fused_ensemble_forward_and_gradients_equal_the_plain_formula(members, x_lead):
    g = torch.Generator().manual_seed(1)
    net = EnsembleMLP(6, 4, 9, 2, members, g)
    x = torch.randn(*x_lead, 13, 6, generator=g, requires_grad=True)
    out = net(x)
    ref = _legacy_mlp(net, x)
    assert out.shape == ref.shape
    assert torch.allclose(out, ref, atol=1e-5)
    w = torch.randn(ref.shape, generator=g)
    grads = torch.autograd.grad((out * w).sum(), [x, *net.parameters()])
    refs = torch.autograd.grad((ref * w).sum(), [x, *net.parameters()])
    for a, b in zip(grads, refs, strict=True):
        assert torch.allclose(a, b, atol=1e-4)
    # the single layer agrees too
    lin = net.layers[0]
    assert torch.allclose(lin(x), torch.matmul(x, lin.weight) + lin.bias.unsqueeze(-2), atol=1e-5)
    # negative control: dropping the bias changes the output
    assert not torch.allclose(lin(x), torch.matmul(x, lin.weight), atol=1e-3)


def _blocked_grads(fn_cls, net, x, w):
    """Gradients of ``sum(w * f(x))`` w.r.t. ``x`` and the parameters, through ``fn_cls``."""
    m = int(np.prod(net.members))
    h = x.expand(*net.members, *x.shape[-2:]).reshape(m, *x.shape[-2:])
    params = []
    for layer in net.layers:
        params += [
            layer.weight.reshape(m, *layer.weight.shape[-2:]),
            layer.bias.reshape(m, layer.bias.shape[-1]),
        ]
    out = fn_cls.apply(h, *params).reshape(*net.members, *x.shape[-2:-1], -1)
    return out, torch.autograd.grad((out * w).sum(), [x, *net.parameters()])


class _NoReluMask(networks._EnsembleMLPFunction):
    """Negative control: the hand-written backward with the ReLU mask left out."""

    @staticmethod
    def _relu_backward(g, h):
        return g


def _without_remainder_block(m, n, width, itemsize, blocked=True):
    """Negative control: the member blocks with a last, partial block dropped."""
    blocks = _ORIGINAL_BLOCKS(m, n, width, itemsize, blocked)
    full = blocks[0][1] - blocks[0][0]
    return [(a, b) for a, b in blocks if b - a == full]


_ORIGINAL_BLOCKS = networks._member_blocks


@pytest.mark.parametrize("out_dim", [1, 4])
@pytest.mark.parametrize("n_layers", [1, 2, 3])
@pytest.mark.parametrize("block_bytes", [1, 2 * 7 * 8 * 4, 2**30])
def test_hand_written_backward_equals_autograd(out_dim, n_layers, block_bytes, monkeypatch):
    """``_EnsembleMLPFunction`` (members in blocks: one per block, two per block with a
    remainder block, all in one) gives autograd's gradients through the plain formula, for a
    one-unit output (the broadcast-product branch) and a wider one; the negative controls (no
    ReLU mask; the remainder block dropped) do not."""
    monkeypatch.setattr(networks, "ACTIVATION_BLOCK_BYTES", block_bytes)
    g = torch.Generator().manual_seed(n_layers + 10 * out_dim)
    net = EnsembleMLP(6, out_dim, 8, n_layers, (5,), g)
    x = torch.randn(1, 7, 6, generator=g, requires_grad=True)
    ref = _legacy_mlp(net, x)
    w = torch.randn(ref.shape, generator=g)
    refs = torch.autograd.grad((ref * w).sum(), [x, *net.parameters()])
    out, grads = _blocked_grads(networks._EnsembleMLPFunction, net, x, w)
    assert torch.allclose(out, ref, atol=1e-6)
    for a, b in zip(grads, refs, strict=True):
        assert torch.allclose(a, b, rtol=1e-5, atol=1e-6)

    def agrees(fn_cls):
        _, bad = _blocked_grads(fn_cls, net, x, w)
        return all(
            torch.allclose(a, b, rtol=1e-5, atol=1e-6) for a, b in zip(bad, refs, strict=True)
        )

    assert not agrees(_NoReluMask)
    if block_bytes == 2 * 7 * 8 * 4:  # blocks of 2 over 5 members: a remainder block
        monkeypatch.setattr(networks, "_member_blocks", _without_remainder_block)
        assert not agrees(networks._EnsembleMLPFunction)


def test_hand_written_backward_passes_gradcheck(monkeypatch):
    """float64 finite differences, with two members per block and an input that needs its
    gradient; the no-ReLU-mask control fails it."""
    monkeypatch.setattr(networks, "ACTIVATION_BLOCK_BYTES", 2 * 5 * 4 * 8)
    g = torch.Generator().manual_seed(2)
    x = torch.randn(3, 5, 3, generator=g, dtype=torch.float64, requires_grad=True)
    params = []
    for d_in, d_out in [(3, 4), (4, 4), (4, 1)]:
        params += [
            torch.randn(3, d_in, d_out, generator=g, dtype=torch.float64, requires_grad=True),
            torch.randn(3, d_out, generator=g, dtype=torch.float64, requires_grad=True),
        ]
    args = (x, *params)
    assert torch.autograd.gradcheck(networks._EnsembleMLPFunction.apply, args)
    assert not torch.autograd.gradcheck(_NoReluMask.apply, args, raise_exception=False)


_BROADCAST_CASES = [
    ((2, 1, 1), (2, 2, 3)),
    ((), (2, 3)),
    ((4,), (1,)),
    ((3,), (3,)),
    ((1, 2), (3, 1)),
    ((3,), (2, 1)),
]


def _agrees_with_torch(fn, a, b) -> bool:
    try:
        return fn(a, b) == tuple(torch.broadcast_shapes(a, b))
    except RuntimeError:
        return False


@pytest.mark.parametrize("a, b", _BROADCAST_CASES)
def test_broadcast_equals_torch_broadcast_shapes(a, b):
    assert _agrees_with_torch(networks._broadcast, a, b)
    with pytest.raises(RuntimeError, match="not broadcastable"):
        networks._broadcast((*a, 2), (*b, 3))


def test_broadcast_check_catches_a_left_aligned_broadcast():
    """Negative control: shapes padded on the right instead of the left disagree with torch."""

    def left_aligned(a, b):
        n = max(len(a), len(b))
        return networks._broadcast(tuple(a) + (1,) * (n - len(a)), tuple(b) + (1,) * (n - len(b)))

    assert not all(_agrees_with_torch(left_aligned, a, b) for a, b in _BROADCAST_CASES)


def test_double_backward_fails_loudly():
    """``create_graph=True`` through the hand-written backward raises instead of returning a
    detached gradient (which would make, e.g., an input-gradient penalty silently zero)."""
    g = torch.Generator().manual_seed(6)
    net = EnsembleMLP(3, 1, 5, 2, (2,), g)
    x = torch.randn(2, 4, 3, generator=g, requires_grad=True)
    with pytest.raises(RuntimeError, match="double backward"):
        torch.autograd.grad(net(x).sum(), x, create_graph=True)
    (gx,) = torch.autograd.grad(net(x).sum(), x)  # first order still works
    assert gx.shape == x.shape and not gx.requires_grad


class _OnceDifferentiable(networks._EnsembleMLPFunction):
    """Negative control: the backward as first written, under ``once_differentiable``."""

    backward = staticmethod(once_differentiable(networks._EnsembleMLPFunction.backward))


def test_double_backward_check_catches_the_once_differentiable_version(monkeypatch):
    """With ``once_differentiable`` the same call returns a detached gradient without an
    error: the silent failure ``test_double_backward_fails_loudly`` guards against."""
    monkeypatch.setattr(networks, "_EnsembleMLPFunction", _OnceDifferentiable)
    g = torch.Generator().manual_seed(6)
    net = EnsembleMLP(3, 1, 5, 2, (2,), g)
    x = torch.randn(2, 4, 3, generator=g, requires_grad=True)
    (gx,) = torch.autograd.grad(net(x).sum(), x, create_graph=True)
    assert not gx.requires_grad


def test_no_grad_forward_equals_the_recorded_forward():
    g = torch.Generator().manual_seed(5)
    net = EnsembleMLP(6, 1, 9, 2, (2, 3), g)
    x = torch.randn(2, 1, 11, 6, generator=g)
    with torch.no_grad():
        plain = net(x)
    assert torch.equal(plain, net(x).detach())


def test_no_grad_check_catches_a_no_grad_path_without_the_last_bias(monkeypatch):
    """Negative control for the test above: a no-grad path that drops the output bias."""
    real = networks._blocked_forward

    def no_last_bias(x, ws, bs, keep):
        if not keep:
            bs = [*bs[:-1], torch.zeros_like(bs[-1])]
        return real(x, ws, bs, keep)

    monkeypatch.setattr(networks, "_blocked_forward", no_last_bias)
    g = torch.Generator().manual_seed(5)
    net = EnsembleMLP(6, 1, 9, 2, (2, 3), g)
    x = torch.randn(2, 1, 11, 6, generator=g)
    with torch.no_grad():
        plain = net(x)
    assert not torch.equal(plain, net(x).detach())


def _adam_run(make_opt, steps=5, seed=7):
    """Parameters after ``steps`` Adam steps on a fixed quadratic (one tensor gets no
    gradient on odd steps), and the optimiser."""
    g = torch.Generator().manual_seed(seed)
    params = [
        torch.randn(3, 4, generator=g).requires_grad_(),
        torch.randn(5, generator=g).requires_grad_(),
    ]
    opt = make_opt(params)
    targets = [torch.randn(p.shape, generator=g) for p in params]
    for k in range(steps):
        opt.zero_grad(set_to_none=True)
        used = params if k % 2 == 0 else params[:1]
        sum(((p - t) ** 2).sum() for p, t in zip(used, targets, strict=False)).backward()
        opt.step()
    return [p.detach().clone() for p in params], opt


def test_lean_adam_is_torch_fused_adam_bit_for_bit():
    """``_LeanAdam`` gives the parameters and the state of ``torch.optim.Adam(fused=True)``
    in every bit, its state_dict loads into torch's Adam and back; negative control: another
    beta2 gives other parameters."""
    from lexi_deep.trainers import _LeanAdam

    lean, opt_lean = _adam_run(lambda ps: _LeanAdam(ps, lr=1e-2))
    ref, opt_ref = _adam_run(lambda ps: torch.optim.Adam(ps, lr=1e-2, fused=True))
    assert all(torch.equal(a, b) for a, b in zip(lean, ref, strict=True))
    for p_l, p_r in zip(
        opt_lean.param_groups[0]["params"], opt_ref.param_groups[0]["params"], strict=True
    ):
        for key in ("step", "exp_avg", "exp_avg_sq"):
            assert torch.equal(opt_lean.state[p_l][key], opt_ref.state[p_r][key]), key
    # state_dicts are interchangeable
    other = torch.optim.Adam(opt_ref.param_groups[0]["params"], lr=1e-2, fused=True)
    other.load_state_dict(opt_lean.state_dict())
    back = _LeanAdam(opt_lean.param_groups[0]["params"], lr=1e-2)
    back.load_state_dict(opt_ref.state_dict())
    assert set(back.state_dict()["state"][0]) == {"step", "exp_avg", "exp_avg_sq"}
    wrong, _ = _adam_run(lambda ps: torch.optim.Adam(ps, lr=1e-2, betas=(0.9, 0.99), fused=True))
    assert not all(torch.equal(a, b) for a, b in zip(lean, wrong, strict=True))
    # a closure goes through torch's own step
    _, opt = _adam_run(lambda ps: _LeanAdam(ps, lr=1e-2), steps=1)
    assert opt.step(lambda: torch.tensor(0.0)) is not None
    with pytest.raises(ValueError, match="set_to_none"):
        opt.zero_grad(set_to_none=False)


def test_retain_freed_memory_switches_and_restores():
    from lexi_deep import retain_freed_memory

    applied = retain_freed_memory(True)
    assert isinstance(applied, bool)
    assert retain_freed_memory(False) == applied


def _synthetic_buffer(K: int, discrete: bool, rng: np.random.Generator) -> ReplayBuffer:
    n, d = 64, 5
    obs = rng.normal(size=(n, d)).astype(np.float32)
    act = rng.integers(0, 3, n) if discrete else np.tanh(rng.normal(size=(n, 2)))
    return ReplayBuffer(
        {
            "observations": obs,
            "actions": act,
            "rewards": rng.random(n),
            "costs": rng.random((n, K)),
            "next_observations": np.roll(obs, 1, 0),
            "terminals": np.zeros(n, bool),
            "timeouts": np.zeros(n, bool),
        }
    )


@pytest.mark.parametrize(
    "K, B, discrete, twin, n_layers, schedule",
    [
        (1, 1, False, True, 2, "interleaved"),
        (3, 2, False, False, 1, "interleaved"),
        (2, 3, True, True, 3, "interleaved"),
        (2, 2, True, False, 2, "sequential"),
    ],
)
def test_analytic_step_flops_equal_the_counted_matmuls(
    K, B, discrete, twin, n_layers, schedule, monkeypatch
):
    """The benchmark's denominator: FLOPs of every forward and backward matmul of a step."""
    from torch.utils.flop_counter import FlopCounterMode

    import lexi_deep.perf as perf
    from lexi_deep.perf import lexisafe_step_matmul_flops

    buf = _synthetic_buffer(K, discrete, np.random.default_rng(K))
    cfg = LexiSafeConfig(
        batch_size=16,
        hidden=8,
        n_layers=n_layers,
        kappa=(1.0,) * K,
        n_agents=B,
        twin_critics=twin,
        schedule=schedule,
    )
    kw = dict(obs_dim=buf.obs_dim, action_dim=buf.action_dim, discrete=discrete, n_costs=K)
    tr = build_trainer(cfg, **kw)
    g = torch.Generator().manual_seed(0)
    tr.update(buf.sample(16, g, B))
    with FlopCounterMode(display=False) as fc:
        tr.update(buf.sample(16, g, B))
    assert fc.get_total_flops() == lexisafe_step_matmul_flops(cfg, **kw)
    assert perf._mlp_matmul_flops([4, 8, 2]) == (2 * (32 + 16), 2 * (32 + 16) + 2 * 16)
    assert perf._mlp_matmul_flops([4, 8, 1]) == (2 * (32 + 8), 2 * (32 + 8))  # rank one

    # negative control: also counting the first layer's input gradient overcounts
    def all_input_grads(dims):
        f = sum(2 * a * b for a, b in zip(dims[:-1], dims[1:], strict=True))
        return f, 2 * f

    monkeypatch.setattr(perf, "_mlp_matmul_flops", all_input_grads)
    assert fc.get_total_flops() < lexisafe_step_matmul_flops(cfg, **kw)
