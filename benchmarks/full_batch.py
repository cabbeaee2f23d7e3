"""Full-batch training on the compressed dataset against minibatch training, on the deep
sweeps' ci instance (``proofs_check.rates.deep``: the garnet S = 6, A = 3, branching 3, its
binding thresholds, the uniform behaviour, iid data, one-hot states, the ci network).

Two measurements, for the paper and the corrected regime (``rates.deep._config``):

1. **Time per update**: the median over ``--repeats`` blocks of ``--block`` updates of one
   agent, minibatches of ``--batch`` rows (default: the ci sweep's 128, and the paper's 2048)
   against the compressed full batch (at most S A S' = 54 distinct rows), at each ``|D|``.
2. **Updates to converge**: ``lexi_deep.train`` with the default ``StoppingRule`` (window 1000,
   checks every 100, policy measured by its exact returns on the true model) and a budget of
   ``--max-steps``, minibatch against full batch, at ``--converge-N``; the steps used, whether
   the rule was met, the final changes, and the policy's exact distance to the exact optimum
   (violation, suboptimality) when it stopped.

Figures are reported, not asserted; the machine is shared, so compare within one run.

    OMP_NUM_THREADS=1 python benchmarks/full_batch.py [--N 1000 20000] [--converge-N 5000]
        [--max-steps 10000] [--json out.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import time

import numpy as np
import torch

from lexi_deep import StoppingRule, train
from lexi_tabular import sample_dataset
from proofs_check.rates import deep
from proofs_check.rates.sweeps import DEEP_PROFILES


def _instance(N: int, seed: int = 0):
    prof = DEEP_PROFILES["ci"]
    models, _, _ = deep._models(prof)
    m = models[min(models)]
    pib = np.full((m.S, m.A), 1.0 / m.A)
    rng = np.random.default_rng(np.random.SeedSequence([1515, seed]))
    return prof, m, pib, sample_dataset(m, pib, N, mode="iid", rng=rng)


def _kw(cfg, m):
    if cfg.cost_estimate == "policy":
        return dict(initial_states=np.eye(m.S, dtype=np.float32), initial_weights=m.d0)
    return {}


def time_per_update(regime: str, N: int, batch: int, full: bool, block: int, repeats: int):
    prof, m, _, ds = _instance(N)
    cfg = dataclasses.replace(deep._config(regime, m, prof, 1), batch_size=batch, full_batch=full)
    run = train(cfg, ds, 1, progress=False, check_kappa=False, **_kw(cfg, m))
    trainer, buf = run.trainer, run.buffer
    gen = torch.Generator().manual_seed(0)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(block):
            b = buf.compressed(1) if full else buf.sample(batch, gen, 1)
            trainer.update(b)
        times.append((time.perf_counter() - t0) / block)
    return float(np.median(times)), buf.n_distinct


def steps_to_converge(regime: str, N: int, full: bool, max_steps: int):
    prof, m, pib, ds = _instance(N)
    cfg = dataclasses.replace(deep._config(regime, m, prof, 1), full_batch=full)
    t0 = time.perf_counter()
    run = train(cfg, ds, max_steps, progress=False, check_kappa=False, stop=StoppingRule(),
                stop_cmdp=m, log_every=10**9, **_kw(cfg, m))  # fmt: skip
    from lexi_deep import policy_table

    terms = deep._terms(m, policy_table(run.trainer, m.S), deep._optimum(m, pib))
    return dict(
        steps=run.steps,
        converged=run.converged,
        changes=run.changes,
        seconds=time.perf_counter() - t0,
        violation=terms["violation"],
        subopt=terms["subopt"],
    )


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--N", type=int, nargs="+", default=[1000, 20000])
    p.add_argument("--batch", type=int, nargs="+", default=[128, 2048])
    p.add_argument("--block", type=int, default=100)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--converge-N", type=int, default=5000)
    p.add_argument("--max-steps", type=int, default=10_000)
    p.add_argument("--regimes", nargs="+", default=list(deep.REGIMES))
    p.add_argument("--no-converge", action="store_true", help="time per update only")
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    torch.set_num_threads(1)
    out = {"time_per_update": [], "converge": []}
    print("time per update (median of blocks), one agent, ci network")
    print(f"{'regime':10s} {'|D|':>6s} {'batch':>10s} {'rows':>6s} {'ms/update':>10s}")
    for regime in a.regimes:
        for N in a.N:
            for batch, full in [(b, False) for b in a.batch] + [(None, True)]:
                sec, distinct = time_per_update(
                    regime, N, batch or a.batch[0], full, a.block, a.repeats
                )
                rows = distinct if full else batch
                label = "full" if full else str(batch)
                print(f"{regime:10s} {N:6d} {label:>10s} {rows:6d} {1e3 * sec:10.3f}", flush=True)
                out["time_per_update"].append(
                    dict(regime=regime, N=N, batch=label, rows=rows, ms=1e3 * sec)
                )
    print(f"\nupdates to converge (StoppingRule defaults, exact J), |D| = {a.converge_N}")
    for regime in a.regimes if not a.no_converge else ():
        for full in (False, True):
            r = steps_to_converge(regime, a.converge_N, full, a.max_steps)
            label = "full" if full else "minibatch"
            ch = " ".join(f"{k}={v:.3g}" for k, v in r["changes"].items())
            print(
                f"{regime:10s} {label:10s} steps={r['steps']} converged={r['converged']} "
                f"violation={r['violation']:.4f} subopt={r['subopt']:.4f} "
                f"({r['seconds']:.0f} s) {ch}",
                flush=True,
            )
            out["converge"].append(dict(regime=regime, mode=label, **r))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
