"""The deep trainer on an accelerator: ``python benchmarks/gpu.py --device cuda``.

For K = 1 and 3 costs, batch 256 and 2048, and B = 1 and 16 batched agents: LexiSafe's
training step (``LexiSafeTrainer.update``, interleaved schedule, the paper's widths) in
steps/s and as a fraction of the device's float32 matmul throughput (the step's matmul
FLOPs counted analytically, ``lexi_deep.perf.lexisafe_step_matmul_flops``, over the rate of
a large ``torch.mm`` measured in the same run), and the ratio of a B = 16 step to a B = 1
step (the target on one GPU: at most 3). Beside it, the same work in a plain CORL-style IQL
written here (separate ``nn.Sequential`` networks, ``torch.optim.Adam``, one agent, one
reward), as the reference an offline-RL user would compare against.

Every timing synchronises the device before reading the clock. ``--smoke`` runs every
configuration for a few steps at tiny sizes on the CPU (the test suite runs it); its
figures mean nothing. Results go to ``--out`` as JSON when given. Figures are reported,
not asserted.
"""

from __future__ import annotations

import argparse
import json
import time
from functools import partial

import numpy as np
import torch
from torch import nn

from lexi_deep import LexiSafeConfig, ReplayBuffer, build_trainer, resolve_device
from lexi_deep.perf import lexisafe_step_matmul_flops
from lexi_deep.training import sampling_generator

OBS_DIM, ACT_DIM, N_DATA = 32, 8, 100_000


def sync(device: torch.device) -> None:
    """Wait for the device's queued work (a no-op on the CPU)."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    elif device.type == "mps":
        torch.mps.synchronize()


def dataset(K: int, n: int, rng: np.random.Generator) -> dict:
    """A synthetic continuous DSRL-layout dataset (only the shapes matter)."""
    obs = rng.normal(size=(n, OBS_DIM)).astype(np.float32)
    return {
        "observations": obs,
        "actions": np.tanh(rng.normal(size=(n, ACT_DIM))).astype(np.float32),
        "rewards": rng.random(n).astype(np.float32),
        "costs": rng.random((n, K)).astype(np.float32),
        "next_observations": np.roll(obs, 1, 0),
        "terminals": np.zeros(n, bool),
        "timeouts": np.zeros(n, bool),
    }


def matmul_gflops(device: torch.device, n: int, seconds: float) -> float:
    """Best float32 ``n x n`` matmul rate on ``device``, GFLOP/s."""
    a = torch.randn(n, n, device=device)
    b = torch.randn(n, n, device=device)
    torch.mm(a, b)
    sync(device)
    best, t_end, n_runs = 0.0, time.perf_counter() + seconds, 0
    while n_runs < 3 or time.perf_counter() < t_end:
        n_runs += 1
        t0 = time.perf_counter()
        torch.mm(a, b)
        sync(device)
        best = max(best, 2 * n**3 / (time.perf_counter() - t0))
    return best / 1e9


def time_steps(step, device: torch.device, seconds: float, min_steps: int) -> float:
    """Median seconds per call of ``step()`` after two warm-up calls."""
    step()
    step()
    sync(device)
    times, t_end = [], time.perf_counter() + seconds
    while len(times) < min_steps or time.perf_counter() < t_end:
        t0 = time.perf_counter()
        step()
        sync(device)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


class PlainIQL:
    """CORL-style IQL on one reward: twin Q, V, tanh-Gaussian actor, ``torch.optim.Adam``."""

    def __init__(self, hidden: int, device: torch.device, seed: int = 0):
        torch.manual_seed(seed)

        def mlp(i, o):
            return nn.Sequential(
                nn.Linear(i, hidden),
                nn.ReLU(),
                nn.Linear(hidden, hidden),
                nn.ReLU(),
                nn.Linear(hidden, o),
            ).to(device)

        self.q1, self.q2 = mlp(OBS_DIM + ACT_DIM, 1), mlp(OBS_DIM + ACT_DIM, 1)
        self.q1_t, self.q2_t = mlp(OBS_DIM + ACT_DIM, 1), mlp(OBS_DIM + ACT_DIM, 1)
        self.v, self.actor = mlp(OBS_DIM, 1), mlp(OBS_DIM, ACT_DIM)
        self.log_std = torch.zeros(ACT_DIM, device=device, requires_grad=True)
        self.q_opt = torch.optim.Adam([*self.q1.parameters(), *self.q2.parameters()], 3e-5)
        self.v_opt = torch.optim.Adam(self.v.parameters(), 3e-5)
        self.pi_opt = torch.optim.Adam([*self.actor.parameters(), self.log_std], 3e-4)

    def update(self, obs, act, rew, next_obs, not_done, gamma=0.995, xi=0.7, beta=1.0):
        sa = torch.cat([obs, act], -1)
        with torch.no_grad():
            q_t = torch.min(self.q1_t(sa), self.q2_t(sa)).squeeze(-1)
            target = rew + gamma * not_done * self.v(next_obs).squeeze(-1)
        v = self.v(obs).squeeze(-1)
        u = q_t - v
        v_loss = (torch.abs(xi - (u < 0).float()) * u**2).mean()
        self.v_opt.zero_grad()
        v_loss.backward()
        self.v_opt.step()
        q_loss = ((self.q1(sa).squeeze(-1) - target) ** 2).mean() + (
            (self.q2(sa).squeeze(-1) - target) ** 2
        ).mean()
        self.q_opt.zero_grad()
        q_loss.backward()
        self.q_opt.step()
        w = torch.exp(beta * (q_t - v.detach())).clamp(max=100.0)
        mean = torch.tanh(self.actor(obs))
        logp = torch.distributions.Normal(mean, self.log_std.exp()).log_prob(act).sum(-1)
        pi_loss = -(w * logp).mean()
        self.pi_opt.zero_grad()
        pi_loss.backward()
        self.pi_opt.step()
        with torch.no_grad():
            for net, tgt in ((self.q1, self.q1_t), (self.q2, self.q2_t)):
                for p, pt in zip(net.parameters(), tgt.parameters(), strict=True):
                    pt.lerp_(p, 0.005)


def lexisafe_step(trainer, buf, batch, g, B) -> None:
    trainer.update(buf.sample(batch, g, B))


def iql_step(iql, buf, batch, g) -> None:
    b = buf.sample(batch, g, 1)
    iql.update(b.obs[0], b.act[0], b.rew[0], b.next_obs[0], b.not_done[0])


def run(device: torch.device, Ks, batches, Bs, hidden, n_data, seconds, min_steps, ref_n):
    rng = np.random.default_rng(0)
    ref = matmul_gflops(device, ref_n, seconds)
    rows = []
    for K in Ks:
        buf = ReplayBuffer(dataset(K, n_data, rng), device=device)
        for batch in batches:
            per_B = {}
            for B in Bs:
                cfg = LexiSafeConfig(
                    batch_size=batch,
                    hidden=hidden,
                    kappa=(1.0,) * K,
                    n_agents=B,
                    device=str(device),
                )
                kw = dict(obs_dim=OBS_DIM, action_dim=ACT_DIM, discrete=False, n_costs=K)
                tr = build_trainer(cfg, **kw)
                g = sampling_generator(0)
                dt = time_steps(
                    partial(lexisafe_step, tr, buf, batch, g, B), device, seconds, min_steps
                )
                flops = lexisafe_step_matmul_flops(cfg, **kw)
                per_B[B] = dt
                rows.append(
                    dict(
                        algo="lexisafe",
                        K=K,
                        batch=batch,
                        B=B,
                        ms_per_step=1e3 * dt,
                        agent_steps_per_s=B / dt,
                        matmul_fraction=flops / dt / 1e9 / ref,
                    )
                )
            if len(Bs) > 1:
                rows[-1]["step_time_ratio"] = per_B[max(Bs)] / per_B[min(Bs)]
                rows[-1]["ratio_of"] = f"B={max(Bs)} step / B={min(Bs)} step"
            if K == Ks[0]:
                iql = PlainIQL(hidden, device)
                g = sampling_generator(0)

                dt = time_steps(partial(iql_step, iql, buf, batch, g), device, seconds, min_steps)
                rows.append(
                    dict(
                        algo="plain IQL (CORL-style)",
                        K=0,
                        batch=batch,
                        B=1,
                        ms_per_step=1e3 * dt,
                        agent_steps_per_s=1 / dt,
                    )
                )
    return {
        "device": str(device),
        "device_name": device_name(device),
        "matmul_gflops": ref,
        "rows": rows,
    }


def device_name(device: torch.device) -> str:
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    return device.type


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--smoke", action="store_true", help="tiny sizes, a few steps (CPU test)")
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--out", default=None, help="write the results as JSON here")
    args = ap.parse_args(argv)
    device = resolve_device(args.device)
    if args.smoke:
        res = run(device, (1, 3), (16,), (1, 2), 8, 256, 0.0, 2, 64)
    else:
        res = run(device, (1, 3), (256, 2048), (1, 16), 128, N_DATA, args.seconds, 20, 8192)
    print(
        f"device: {res['device']} ({res['device_name']}), matmul {res['matmul_gflops']:.1f} GFLOP/s"
    )
    for r in res["rows"]:
        extra = f" matmul fraction {r['matmul_fraction']:.3f}" if "matmul_fraction" in r else ""
        if "step_time_ratio" in r:
            extra += f"; {r['ratio_of']} {r['step_time_ratio']:.2f}"
        print(
            f"{r['algo']:24s} K={r['K']} batch={r['batch']:5d} B={r['B']:2d}: "
            f"{r['ms_per_step']:.3f} ms/step, {r['agent_steps_per_s']:.1f} agent-steps/s{extra}"
        )
    if args.out:
        with open(args.out, "w") as f:
            json.dump(res, f, indent=2)
    return res


if __name__ == "__main__":
    main()
