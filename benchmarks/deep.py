"""Gradient steps per second of LexiSafe (lexi_deep) against the machine's matmul throughput.

For each batch size (256, 2048), number of costs K (1, 3), hidden width 128 and B agents
(1, 16), one ``LexiSafeTrainer.update`` is timed; its FLOPs (every forward and backward
matmul) are counted by ``torch.utils.flop_counter.FlopCounterMode``; the achieved FLOP rate
is reported as a fraction of a large float32 matmul's rate measured in the same run with
the same thread count. Figures are reported, not asserted.

``--compare`` times two implementations of the same step, alternating blocks of steps on
the same trainer so that load from other processes hits both alike (medians reported):

* ``before``: the ensemble forward of commit 473b99e (``torch.matmul`` broadcasting, a
  separate bias add, out-of-place ReLU) with glibc's default allocator settings;
* ``after``: the current forward (one ``baddbmm`` per layer with the bias as accumulator,
  in-place ReLU on the flattened member axis) with ``retain_freed_memory()`` (no
  per-step page faults on large activations).

    python benchmarks/deep.py [--threads N] [--seconds S] [--json out.json] [--compare]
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
    LexiSafeConfig,
    ReplayBuffer,
    build_trainer,
    retain_freed_memory,
    sampling_generator,
)

_CURRENT_FORWARD = EnsembleMLP.forward


def _legacy_forward(self: EnsembleMLP, x: torch.Tensor) -> torch.Tensor:
    """``EnsembleMLP.forward`` as of commit 473b99e (the "before" of ``--compare``)."""
    last = len(self.layers) - 1
    for i, layer in enumerate(self.layers):
        x = torch.matmul(x, layer.weight) + layer.bias.unsqueeze(-2)
        if i < last:
            x = torch.relu(x)
    return x


def set_variant(name: str) -> None:
    """Switch the process to the ``before`` or ``after`` implementation."""
    if name == "before":
        EnsembleMLP.forward = _legacy_forward
        retain_freed_memory(False)
    else:
        EnsembleMLP.forward = _CURRENT_FORWARD
        retain_freed_memory(True)


OBS_DIM, ACT_DIM, N_DATA = 32, 4, 20_000


def matmul_gflops(n: int = 2048, seconds: float = 1.0) -> float:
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


def bench(batch: int, K: int, B: int, seconds: float) -> dict:
    cfg = LexiSafeConfig(batch_size=batch, hidden=128, kappa=(1.0,) * K, n_agents=B)
    buf = ReplayBuffer(dataset(K, np.random.default_rng(0)))
    tr = build_trainer(
        cfg, obs_dim=buf.obs_dim, action_dim=buf.action_dim, discrete=False, n_costs=K
    )
    g = sampling_generator(0)
    tr.update(buf.sample(batch, g, B))  # warm-up
    with FlopCounterMode(display=False) as fc:
        tr.update(buf.sample(batch, g, B))
    flops = fc.get_total_flops()
    n, t0 = 0, time.perf_counter()
    while n < 3 or time.perf_counter() - t0 < seconds:
        tr.update(buf.sample(batch, g, B))
        n += 1
    dt = (time.perf_counter() - t0) / n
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


def bench_compare(batch: int, K: int, B: int, seconds: float, reps: int = 3) -> list[dict]:
    """Alternate ``before`` / ``after`` blocks on one trainer; one row per variant."""
    cfg = LexiSafeConfig(batch_size=batch, hidden=128, kappa=(1.0,) * K, n_agents=B)
    buf = ReplayBuffer(dataset(K, np.random.default_rng(0)))
    tr = build_trainer(
        cfg, obs_dim=buf.obs_dim, action_dim=buf.action_dim, discrete=False, n_costs=K
    )
    g = sampling_generator(0)
    flops, times = {}, {"before": [], "after": []}
    for v in times:
        set_variant(v)
        tr.update(buf.sample(batch, g, B))  # warm-up
        with FlopCounterMode(display=False) as fc:
            tr.update(buf.sample(batch, g, B))
        flops[v] = fc.get_total_flops()
    block = seconds / reps
    for _ in range(reps):
        for v in times:
            set_variant(v)
            tr.update(buf.sample(batch, g, B))
            n, t0 = 0, time.perf_counter()
            while n < 2 or time.perf_counter() - t0 < block:
                tr.update(buf.sample(batch, g, B))
                n += 1
            times[v].append((time.perf_counter() - t0) / n)
    set_variant("after")
    rows = []
    for v, ts in times.items():
        dt = float(np.median(ts))
        rows.append(
            {
                "variant": v,
                "batch": batch,
                "K": K,
                "B": B,
                "steps_per_s": 1 / dt,
                "ms_per_step": 1e3 * dt,
                "ms_per_agent_step": 1e3 * dt / B,
                "gflop_per_step": flops[v] / 1e9,
                "gflops": flops[v] / dt / 1e9,
                "networks": B * (2 * (1 + K) + (1 + K) + 1),
            }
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
    for batch, K, B in itertools.product([256, 2048], [1, 3], args.agents):
        for r in bench_compare(batch, K, B, args.seconds):
            r["fraction_of_matmul"] = r["gflops"] / peak
            rows.append(r)
            print(
                f"{r['variant']:>7} {batch:>6} {K:>2} {B:>3} {r['steps_per_s']:>9.2f} "
                f"{r['ms_per_agent_step']:>9.2f} {r['gflop_per_step']:>9.3f} "
                f"{r['gflops']:>8.1f} {r['fraction_of_matmul']:>6.2f}"
            )
    peak_end = matmul_gflops()
    print(f"matmul again at the end: {peak_end:.1f} GFLOP/s")
    by = {(r["variant"], r["batch"], r["K"], r["B"]): r for r in rows}
    for v, batch in itertools.product(("before", "after"), [256, 2048]):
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=torch.get_num_threads())
    ap.add_argument("--seconds", type=float, default=2.0)
    ap.add_argument("--agents", type=int, nargs="+", default=[1, 16])
    ap.add_argument("--json", type=str, default=None)
    ap.add_argument("--compare", action="store_true", help="before / after the speed fixes")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    if args.compare:
        main_compare(args)
        return
    retain_freed_memory()
    peak = matmul_gflops()
    print(f"threads {args.threads}; float32 2048^3 matmul: {peak:.1f} GFLOP/s")
    rows = []
    hdr = (
        f"{'batch':>6} {'K':>2} {'B':>3} {'steps/s':>9} {'ms/agent':>9} {'GFLOP/st':>9} "
        f"{'GFLOP/s':>8} {'frac':>6}"
    )
    print(hdr)
    for batch, K, B in itertools.product([256, 2048], [1, 3], args.agents):
        r = bench(batch, K, B, args.seconds)
        r["fraction_of_matmul"] = r["gflops"] / peak
        rows.append(r)
        print(
            f"{batch:>6} {K:>2} {B:>3} {r['steps_per_s']:>9.2f} {r['ms_per_agent_step']:>9.2f} "
            f"{r['gflop_per_step']:>9.3f} {r['gflops']:>8.1f} {r['fraction_of_matmul']:>6.2f}"
        )
    by = {(r["batch"], r["K"], r["B"]): r for r in rows}
    for batch, B in itertools.product([256, 2048], args.agents):
        r1, r3 = by[(batch, 1, B)], by[(batch, 3, B)]
        print(
            f"batch {batch} B {B}: time(K=3)/time(K=1) = "
            f"{r3['ms_per_step'] / r1['ms_per_step']:.2f}, networks ratio "
            f"{r3['networks'] / r1['networks']:.2f}"
        )
        if B != 1 and (batch, 1, 1) in by:
            for K in (1, 3):
                ratio = by[(batch, K, B)]["ms_per_agent_step"] / by[(batch, K, 1)]["ms_per_step"]
                print(f"batch {batch} K {K}: per-agent time B={B} / B=1 = {ratio:.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"threads": args.threads, "matmul_gflops": peak, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
