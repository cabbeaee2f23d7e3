"""Gradient steps per second of LexiSafe (lexi_deep) against the machine's matmul throughput.

For each batch size (256, 2048), number of costs K (1, 3), hidden width 128 and B agents
(1, 16), one ``LexiSafeTrainer.update`` is timed; its FLOPs (every forward and backward
matmul) are counted by ``torch.utils.flop_counter.FlopCounterMode``; the achieved FLOP rate
is reported as a fraction of a large float32 matmul's rate (2048^3, the same thread count)
measured in the same run. Figures are reported, not asserted.

Two fractions are printed. The *paired fraction* is the measure for the speed target
(at least 0.40 at batch 2048): steps run back to back in blocks of ``BLOCK_SECONDS`` (the
first step after the reference untimed), each block is followed by ``REF_REPEATS``
reference matmuls, each block gives (its FLOP rate) / (the median of those matmuls' rates),
and the median over the blocks is reported with its quartiles. It was chosen (third speed
round) because this VM's matmul rate drifts between about 160 and 340 GFLOP/s within one
run, so a reference measured seconds away from a step can be off by 2x either way. (Pairing
single steps with single matmuls was tried first and dropped: a step right after a matmul
ran 13-14% slower than in steady state at K = 1, B = 1, median of 12 (``--diagnostics``,
part (a)), because the matmul's 48 MB
evict the step's working set.) The second, conservative fraction is the mean step time
against the best reference of the whole run (measured before every row), the measure of the
earlier rounds.

The FLOP count is checked against the analytic count of
``lexi_deep.perf.lexisafe_step_matmul_flops`` (forward ``2 N d_in d_out`` per layer and
member; backward the weight gradient of every layer and the input gradient of every layer
but the first) and the run stops if they disagree.

``--compare`` times two implementations of the same step on two trainers of one seed,
alternating single steps (each pair sees the same load from other processes); it reports
the median step time of each and the median and quartiles of the per-pair time ratio:

* ``before``: the step of the second speed round: the ensemble MLP through autograd (one
  ``bmm`` per layer over all members, bias added in place, in-place ReLU), the Gaussian
  log-density through ``torch.distributions.Normal``, one backward of ``q_loss + v_loss``
  after both critic forwards, and ``torch.optim.Adam(fused=True)``;
* ``after``: the current step: the hand-written, member-blocked MLP forward and backward
  (``lexi_deep.networks._EnsembleMLPFunction``), the written-out log-density, Q's backward
  before V's forward, and ``_LeanAdam`` (the same fused kernel).

Both compute the same parameters (checked after the run: equal to float32 rounding). Both use
``retain_freed_memory()``. On a machine shared with other jobs, use 1 thread or read
``lexi_deep/BENCHMARKS.md`` on OpenMP's spin-waiting first.

``--diagnostics`` prints the figures behind the analysis of ``lexi_deep/BENCHMARKS.md``:
(a) a step right after a reference matmul against a steady-state one, (b) the step time at
batch 16 (the fixed per-step cost), (c) the largest relative gradient difference between
``before`` and ``after`` at full size, (d) the member-block size, 1 and 4 MiB against 2 MiB.

    python benchmarks/deep.py [--threads N] [--seconds S] [--batches 256 2048]
                              [--agents 1 16] [--json out.json] [--compare | --diagnostics]
"""

from __future__ import annotations

import argparse
import itertools
import json
import time

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from lexi_deep import (
    EnsembleMLP,
    GaussianPolicy,
    IQLTrainer,
    LexiSafeConfig,
    ReplayBuffer,
    build_trainer,
    lexisafe_step_matmul_flops,
    networks,
    retain_freed_memory,
    sampling_generator,
    soft_update,
)
from lexi_deep.losses import expectile_loss, td_loss


def _autograd_forward(self: EnsembleMLP, x: torch.Tensor) -> torch.Tensor:
    """``EnsembleMLP.forward`` of the second round (the ``before`` of ``--compare``): autograd
    through one ``bmm`` per layer over all members."""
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
            h = torch.relu_(h)
    return h.reshape(*lead, n, h.shape[-1])


def _distributions_log_prob(self: GaussianPolicy, obs: torch.Tensor, act: torch.Tensor):
    """``GaussianPolicy.log_prob`` of the second round: through ``torch.distributions``."""
    mean, std = self.mean_std(obs)
    return torch.distributions.Normal(mean, std).log_prob(act).sum(-1)


def _one_backward_critic_step(self, batch):
    """``IQLTrainer.critic_step`` of the second round: one backward of ``q_loss + v_loss``
    after both forwards."""
    cfg, crit = self.config, self.critics
    signal = self.signals(batch)
    with torch.no_grad():
        v_next = crit.values(batch.next_obs)
        q_t = crit.q_values(batch.obs, batch.act, target=True)
        q_t = torch.cat([q_t[:, :, :1].amin(1), q_t[:, :, 1:].amax(1)], dim=1)
    q = crit.q_values(batch.obs, batch.act)
    q_loss = td_loss(
        q, signal[:, None], v_next[:, None], batch.not_done[:, None, None], cfg.gamma
    ).mean(-1)
    v = crit.values(batch.obs)
    v_loss = expectile_loss(q_t - v, self.xi[:, None]).mean(-1)
    q_sum, v_sum = q_loss.sum(), v_loss.sum()
    info = {"q_loss": float(q_sum) / cfg.n_agents, "v_loss": float(v_sum) / cfg.n_agents}
    self.critic_opt.zero_grad(set_to_none=True)
    (q_sum + v_sum).backward()
    self.critic_opt.step()
    with torch.no_grad():
        v_new = crit.values(batch.obs)
        adv = q_t - v_new
    soft_update(crit.q_target, crit.q, cfg.tau)
    return adv, v_new, info


def torch_adam(tr) -> None:
    """Give ``tr`` the second round's optimisers: ``torch.optim.Adam(fused=True)`` (the
    current ``_LeanAdam`` calls the same kernel with less bookkeeping)."""
    tr.critic_opt = torch.optim.Adam(
        tr.critic_opt.param_groups[0]["params"], lr=tr.config.critic_lr, fused=True
    )
    tr.policy_opts = [
        torch.optim.Adam(tr.policy.parameters(), lr=tr.config.actor_lr, fused=True)
        for _ in tr.policy_opts
    ]


_VARIANTS = {
    "after": (EnsembleMLP.forward, GaussianPolicy.log_prob, IQLTrainer.critic_step),
    "before": (_autograd_forward, _distributions_log_prob, _one_backward_critic_step),
}


def set_variant(name: str) -> None:
    """Switch the process to the ``before`` or ``after`` step."""
    EnsembleMLP.forward, GaussianPolicy.log_prob, IQLTrainer.critic_step = _VARIANTS[name]


OBS_DIM, ACT_DIM, N_DATA = 32, 4, 20_000
REF_N = 2048  # the reference: a float32 REF_N^3 matmul
BLOCK_SECONDS, REF_REPEATS, MIN_BLOCKS = 0.5, 3, 5  # the pairing of steps and reference


def matmul_gflops(n: int = REF_N, seconds: float = 1.0) -> float:
    """Best-of float32 ``n x n`` matmul rate in GFLOP/s (2 n^3 FLOPs each)."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    torch.mm(a, b)
    best, t_end = 0.0, time.perf_counter() + seconds
    while time.perf_counter() < t_end:
        t = time.perf_counter()
        torch.mm(a, b)
        best = max(best, 2 * n**3 / (time.perf_counter() - t))
    return best / 1e9


def dataset(K: int, rng: np.random.Generator) -> dict:
    """A synthetic continuous DSRL-layout dataset (shapes only matter here)."""
    obs = rng.normal(size=(N_DATA, OBS_DIM)).astype(np.float32)
    return {
        "observations": obs,
        "actions": np.tanh(rng.normal(size=(N_DATA, ACT_DIM))),
        "rewards": rng.random(N_DATA),
        "costs": rng.random((N_DATA, K)),
        "next_observations": np.roll(obs, 1, 0),
        "terminals": np.zeros(N_DATA, bool),
        "timeouts": np.zeros(N_DATA, bool),
    }


def checked_flops(counted: int, cfg: LexiSafeConfig, buf: ReplayBuffer, K: int) -> int:
    """The counted FLOPs, after checking them against the analytic count."""
    want = lexisafe_step_matmul_flops(
        cfg, obs_dim=buf.obs_dim, action_dim=buf.action_dim, discrete=False, n_costs=K
    )
    if counted != want:
        raise SystemExit(f"FLOP count {counted} != analytic {want} for {cfg}")
    return counted


def setup(batch: int, K: int, B: int, n_trainers: int = 1):
    """The benchmark's config, buffer and ``n_trainers`` trainers of one seed."""
    cfg = LexiSafeConfig(batch_size=batch, hidden=128, kappa=(1.0,) * K, n_agents=B)
    buf = ReplayBuffer(dataset(K, np.random.default_rng(0)))
    kw = dict(obs_dim=buf.obs_dim, action_dim=buf.action_dim, discrete=False, n_costs=K)
    return cfg, buf, [build_trainer(cfg, **kw) for _ in range(n_trainers)]


def bench(batch: int, K: int, B: int, seconds: float) -> dict:
    cfg, buf, (tr,) = setup(batch, K, B)
    g = sampling_generator(0)
    tr.update(buf.sample(batch, g, B))  # warm-up
    with FlopCounterMode(display=False) as fc:
        tr.update(buf.sample(batch, g, B))
    flops = checked_flops(fc.get_total_flops(), cfg, buf, K)
    # Paired with the reference, block by block: steps run back to back for BLOCK_SECONDS
    # (the first step after the reference is not timed: the matmul's 48 MB evict the step's
    # working set, which made a K = 1, B = 1 step 13-14% slower), then REF_REPEATS matmuls
    # measure the machine right there (the host's speed drifts by up to 2x within a run).
    a, b = torch.randn(REF_N, REF_N), torch.randn(REF_N, REF_N)
    torch.mm(a, b)
    steps, fractions, refs = [], [], []
    t_end = time.perf_counter() + seconds
    while len(fractions) < MIN_BLOCKS or time.perf_counter() < t_end:
        tr.update(buf.sample(batch, g, B))  # untimed: caches refilled after the matmuls
        block, t_block = [], time.perf_counter() + BLOCK_SECONDS
        while len(block) < 2 or time.perf_counter() < t_block:
            t0 = time.perf_counter()
            tr.update(buf.sample(batch, g, B))
            block.append(time.perf_counter() - t0)
        ref = []
        for _ in range(REF_REPEATS):
            t0 = time.perf_counter()
            torch.mm(a, b)
            ref.append(2 * REF_N**3 / (time.perf_counter() - t0) / 1e9)
        steps += block
        refs.append(float(np.median(ref)))
        fractions.append(flops / float(np.mean(block)) / 1e9 / refs[-1])
    row = _row(batch, K, B, float(np.mean(steps)), flops)
    row["median_ms_per_step"] = 1e3 * float(np.median(steps))
    row["n_steps"] = len(steps)
    row["n_blocks"] = len(fractions)
    row["paired_fraction"] = float(np.median(fractions))
    row["paired_fraction_q1"] = float(np.percentile(fractions, 25))
    row["paired_fraction_q3"] = float(np.percentile(fractions, 75))
    row["paired_matmul_gflops_median"] = float(np.median(refs))
    return row


def _row(batch: int, K: int, B: int, dt: float, flops: float) -> dict:
    """One result row: a step of ``dt`` seconds doing ``flops`` matmul FLOPs."""
    return {
        "batch": batch,
        "K": K,
        "B": B,
        "steps_per_s": 1 / dt,
        "ms_per_step": 1e3 * dt,
        "ms_per_agent_step": 1e3 * dt / B,
        "gflop_per_step": flops / 1e9,
        "gflops": flops / dt / 1e9,
        "networks": B * (2 * (1 + K) + (1 + K) + 1),
    }


def bench_compare(batch: int, K: int, B: int, pairs: int) -> list[dict]:
    """``pairs`` alternating single steps of ``before`` and ``after`` on two trainers of one
    seed; one row each (median step time), plus the per-pair ratio after / before and the
    largest parameter difference between the two trainers at the end."""
    cfg, buf, (tr_before, tr_after) = setup(batch, K, B, 2)
    trainers = {"before": tr_before, "after": tr_after}
    torch_adam(trainers["before"])
    gens = {v: sampling_generator(0) for v in trainers}
    flops, times = {}, {v: [] for v in trainers}
    for v, tr in trainers.items():
        set_variant(v)
        tr.update(buf.sample(batch, gens[v], B))  # warm-up
        with FlopCounterMode(display=False) as fc:
            tr.update(buf.sample(batch, gens[v], B))
        flops[v] = fc.get_total_flops()
    checked_flops(flops["after"], cfg, buf, K)
    for _ in range(pairs):
        for v, tr in trainers.items():
            set_variant(v)
            b = buf.sample(batch, gens[v], B)
            t0 = time.perf_counter()
            tr.update(b)
            times[v].append(time.perf_counter() - t0)
    set_variant("after")
    diff = max(
        float((p - q).abs().max())
        for p, q in zip(
            [*trainers["before"].policy.parameters(), *trainers["before"].critics.parameters()],
            [*trainers["after"].policy.parameters(), *trainers["after"].critics.parameters()],
            strict=True,
        )
    )
    ratio = np.array(times["after"]) / np.array(times["before"])
    rows = []
    for v, ts in times.items():
        # the same work for both: the "after" count (the rank-one products of "before" are
        # matmuls there, uncounted here; see lexi_deep.perf)
        rows.append({"variant": v, **_row(batch, K, B, float(np.median(ts)), flops["after"])})
    rows[-1].update(
        ratio_median=float(np.median(ratio)),
        ratio_q1=float(np.percentile(ratio, 25)),
        ratio_q3=float(np.percentile(ratio, 75)),
        max_param_diff=diff,
    )
    return rows


def main_compare(args: argparse.Namespace) -> None:
    """``--compare``: before / after rows and ratios, all in one run."""
    peak = matmul_gflops()
    print(f"threads {args.threads}; float32 2048^3 matmul: {peak:.1f} GFLOP/s")
    print(
        f"{'variant':>7} {'batch':>6} {'K':>2} {'B':>3} {'steps/s':>9} {'ms/agent':>9} "
        f"{'GFLOP/st':>9} {'GFLOP/s':>8} {'frac':>6}"
    )
    rows = []
    for batch, K, B in itertools.product(args.batches, [1, 3], args.agents):
        for r in bench_compare(batch, K, B, args.pairs):
            r["fraction_of_matmul"] = r["gflops"] / peak
            rows.append(r)
            print(
                f"{r['variant']:>7} {batch:>6} {K:>2} {B:>3} {r['steps_per_s']:>9.2f} "
                f"{r['ms_per_agent_step']:>9.2f} {r['gflop_per_step']:>9.3f} "
                f"{r['gflops']:>8.1f} {r['fraction_of_matmul']:>6.2f}"
            )
        print(
            f"        after / before per pair: median {r['ratio_median']:.3f} "
            f"[{r['ratio_q1']:.3f}, {r['ratio_q3']:.3f}]; max |param diff| "
            f"{r['max_param_diff']:.1e}"
        )
    peak_end = matmul_gflops()
    print(f"matmul again at the end: {peak_end:.1f} GFLOP/s")
    by = {(r["variant"], r["batch"], r["K"], r["B"]): r for r in rows}
    for v, batch in itertools.product(("before", "after"), args.batches):
        for B in args.agents:
            r1, r3 = by[(v, batch, 1, B)], by[(v, batch, 3, B)]
            print(
                f"{v} batch {batch} B {B}: time(K=3)/time(K=1) = "
                f"{r3['ms_per_step'] / r1['ms_per_step']:.2f} (networks ratio "
                f"{r3['networks'] / r1['networks']:.2f})"
            )
        for K in (1, 3):
            for B in args.agents:
                if B != 1 and (v, batch, K, 1) in by:
                    ratio = (
                        by[(v, batch, K, B)]["ms_per_agent_step"]
                        / by[(v, batch, K, 1)]["ms_per_step"]
                    )
                    print(f"{v} batch {batch} K {K}: per-agent time B={B} / B=1 = {ratio:.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(
                {
                    "threads": args.threads,
                    "matmul_gflops": peak,
                    "matmul_gflops_end": peak_end,
                    "rows": rows,
                },
                f,
                indent=1,
            )


def _median_iqr(x) -> str:
    return f"{np.median(x):.3f} [{np.percentile(x, 25):.3f}, {np.percentile(x, 75):.3f}]"


def main_diagnostics(args: argparse.Namespace) -> None:
    """``--diagnostics``: the figures behind the analysis in ``lexi_deep/BENCHMARKS.md``
    (third round), each printed with what it measures."""
    # (a) a step right after a reference matmul against a steady-state step (K = 1, B = 1)
    _, buf, (tr,) = setup(2048, 1, 1)
    g = sampling_generator(0)
    a, b = torch.randn(REF_N, REF_N), torch.randn(REF_N, REF_N)
    for _ in range(3):
        tr.update(buf.sample(2048, g, 1))
    ratios = []
    for _ in range(12):
        torch.mm(a, b)
        t0 = time.perf_counter()
        tr.update(buf.sample(2048, g, 1))
        after_mm = time.perf_counter() - t0
        for _ in range(2):
            tr.update(buf.sample(2048, g, 1))
        t0 = time.perf_counter()
        tr.update(buf.sample(2048, g, 1))
        ratios.append(after_mm / (time.perf_counter() - t0))
    print(
        "(a) K=1 B=1 batch 2048: step after a matmul / steady step, 12 pairs: "
        + _median_iqr(ratios)
    )
    # (b) the fixed per-step cost: batch 16, where the matmuls cost nothing
    for K in (1, 3):
        _, buf, (tr,) = setup(16, K, 1)
        for _ in range(20):
            tr.update(buf.sample(16, g, 1))
        ts = []
        for _ in range(100):
            batch = buf.sample(16, g, 1)
            t0 = time.perf_counter()
            tr.update(batch)
            ts.append(time.perf_counter() - t0)
        print(f"(b) batch 16, K={K}, B=1: median step {1e3 * np.median(ts):.2f} ms")
    # (c) before / after gradients on the same parameters at full size
    _, buf, (tr,) = setup(2048, 3, 16)
    batch = buf.sample(2048, sampling_generator(0), 16)
    crit, grads = tr.critics, {}
    for v in ("before", "after"):
        set_variant(v)
        loss = (crit.q_values(batch.obs, batch.act) ** 2).mean() + (
            crit.values(batch.obs) ** 2
        ).mean()
        params = [*crit.q.parameters(), *crit.v.parameters()]
        grads[v] = torch.autograd.grad(loss, params)
        grads[v] += torch.autograd.grad(
            tr.policy.log_prob(batch.obs, batch.act).mean(), list(tr.policy.parameters())
        )
    set_variant("after")
    rel = max(
        float((x - y).abs().max() / y.abs().max())
        for x, y in zip(grads["before"], grads["after"], strict=True)
    )
    print(f"(c) K=3 B=16 batch 2048: max |grad before - after| / max |grad after|: {rel:.1e}")
    # (d) the member-block size, step-for-step pairs against 2 MiB
    sizes = {"2MiB": 2 * 2**20, "1MiB": 2**20, "4MiB": 4 * 2**20}
    for K, B in [(1, 1), (3, 1), (1, 16), (3, 16)]:
        _, buf, trs = setup(2048, K, B, len(sizes))
        gens = [sampling_generator(0) for _ in trs]
        times = {v: [] for v in sizes}
        for rep in range(42 if B == 1 else 10):
            for (v, size), tr, gen in zip(sizes.items(), trs, gens, strict=True):
                networks.ACTIVATION_BLOCK_BYTES = size
                batch = buf.sample(2048, gen, B)
                t0 = time.perf_counter()
                tr.update(batch)
                if rep >= 2:  # two warm-up rounds
                    times[v].append(time.perf_counter() - t0)
        networks.ACTIVATION_BLOCK_BYTES = sizes["2MiB"]
        base = np.array(times["2MiB"])
        cells = [f"{v}/2MiB {_median_iqr(np.array(times[v]) / base)}" for v in ("1MiB", "4MiB")]
        print(f"(d) K={K} B={B} block size, per-pair time ratio: " + "; ".join(cells))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=torch.get_num_threads())
    ap.add_argument("--seconds", type=float, default=2.0)
    ap.add_argument("--agents", type=int, nargs="+", default=[1, 16])
    ap.add_argument("--batches", type=int, nargs="+", default=[256, 2048])
    ap.add_argument("--json", type=str, default=None)
    ap.add_argument("--compare", action="store_true", help="before / after the speed fixes")
    ap.add_argument("--pairs", type=int, default=30, help="--compare: alternating step pairs")
    ap.add_argument(
        "--diagnostics", action="store_true", help="the analysis figures of BENCHMARKS.md"
    )
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    retain_freed_memory()
    if args.compare:
        main_compare(args)
        return
    if args.diagnostics:
        main_diagnostics(args)
        return
    # The reference is measured before every row and the best of all of them is used: this
    # machine's attainable matmul rate varies by 2x from minute to minute (a shared VM), and
    # the best one bounds what the trainer could reach (a conservative fraction).
    refs = [matmul_gflops()]
    print(f"threads {args.threads}; float32 2048^3 matmul: {refs[0]:.1f} GFLOP/s (first)")
    rows = []
    hdr = (
        f"{'batch':>6} {'K':>2} {'B':>3} {'steps/s':>9} {'ms/agent':>9} {'GFLOP/st':>9} "
        f"{'GFLOP/s':>8} {'frac':>6}"
    )
    print(hdr)
    for batch, K, B in itertools.product(args.batches, [1, 3], args.agents):
        refs.append(matmul_gflops(seconds=0.5))
        r = bench(batch, K, B, args.seconds)
        r["matmul_gflops_before"] = refs[-1]
        r["fraction_of_matmul"] = r["gflops"] / refs[-1]
        rows.append(r)
        print(
            f"{batch:>6} {K:>2} {B:>3} {r['steps_per_s']:>9.2f} {r['ms_per_agent_step']:>9.2f} "
            f"{r['gflop_per_step']:>9.3f} {r['gflops']:>8.1f} {r['fraction_of_matmul']:>6.2f}"
        )
    peak = max(refs)
    print(f"matmul reference over the run: min {min(refs):.1f}, max {peak:.1f} GFLOP/s")
    print("fraction of the best reference of the run (frac above: of the one just before):")
    for r in rows:
        r["fraction_of_best_matmul"] = r["gflops"] / peak
        frac = r["fraction_of_best_matmul"]
        print(f"  batch {r['batch']:>5} K {r['K']} B {r['B']:>2}: {frac:.2f}")
    print("paired fraction (the target's measure): median over blocks of a block's FLOP rate")
    print("over the median rate of the matmuls run right after it [quartiles]:")
    for r in rows:
        print(
            f"  batch {r['batch']:>5} K {r['K']} B {r['B']:>2}: {r['paired_fraction']:.2f} "
            f"[{r['paired_fraction_q1']:.2f}, {r['paired_fraction_q3']:.2f}] over "
            f"{r['n_blocks']} blocks ({r['n_steps']} steps); matmul median "
            f"{r['paired_matmul_gflops_median']:.0f} GFLOP/s"
        )
    # Ratios of step times, raw and drift-corrected: a step's time in units of the adjacent
    # reference matmul's time is (FLOPs / paired fraction) / (matmul rate), so the corrected
    # ratio of two rows is their FLOP ratio times the inverse ratio of their paired fractions.
    by = {(r["batch"], r["K"], r["B"]): r for r in rows}

    def corrected(num: dict, den: dict, per_agent: bool = False) -> float:
        scale = den["B"] / num["B"] if per_agent else 1.0
        return (
            scale
            * (num["gflop_per_step"] / num["paired_fraction"])
            / (den["gflop_per_step"] / den["paired_fraction"])
        )

    for batch, B in itertools.product(args.batches, args.agents):
        r1, r3 = by[(batch, 1, B)], by[(batch, 3, B)]
        r1["k_ratio_raw"] = r3["ms_per_step"] / r1["ms_per_step"]
        r1["k_ratio_corrected"] = corrected(r3, r1)
        print(
            f"batch {batch} B {B}: time(K=3)/time(K=1) = {r1['k_ratio_raw']:.2f} raw, "
            f"{r1['k_ratio_corrected']:.2f} drift-corrected; FLOP ratio "
            f"{r3['gflop_per_step'] / r1['gflop_per_step']:.2f}, networks ratio "
            f"{r3['networks'] / r1['networks']:.2f}"
        )
        if B != 1 and (batch, 1, 1) in by:
            for K in (1, 3):
                rb, r_one = by[(batch, K, B)], by[(batch, K, 1)]
                rb["per_agent_ratio_raw"] = rb["ms_per_agent_step"] / r_one["ms_per_step"]
                rb["per_agent_ratio_corrected"] = corrected(rb, r_one, per_agent=True)
                print(
                    f"batch {batch} K {K}: per-agent time B={B} / B=1 = "
                    f"{rb['per_agent_ratio_raw']:.2f} raw, "
                    f"{rb['per_agent_ratio_corrected']:.2f} drift-corrected"
                )
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"threads": args.threads, "matmul_gflops": peak, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
