"""The printed recipe at infinite data, over its iteration count: the curve of (violation,
suboptimality) of LexiSafe as the paper specifies it, tabular and deep, on the deep sweeps'
instance.

Why a curve. The paper-regime multiplier update ``lambda <- max(0, lambda + lambda_lr (C_hat -
kappa))`` uses ``C_hat = E_D[V^c_IQL]``, which does not depend on the policy
(``alg.lambda_update``): while ``C_hat > kappa``, lambda grows by the same amount every
iteration and has no fixed point. The stopping rule (``lexi_deep.convergence``; the tabular
``stop_tol`` of ``lexisafe_tabular``) is never met, so no single "final" value is the
algorithm's answer: a truncated value is one point on a trade-off set by the iteration count.
The question Theorems 1 and 2 ask of the algorithm at infinite data is whether *some* count
brings both the violation and the suboptimality within their bounds, which vanish as
``|D| -> infinity`` (every term is ``O(sqrt(C / |D|))``).

Procedure (fixed before running):

* Instance: ``proofs_check.rates.deep``'s ci garnet (S = 6, A = 3, branching 3, gamma = 0.8)
  with K = 1 and K = 2 binding costs, the uniform behaviour; the true model (infinite data).
* Tabular: ``lexisafe_tabular`` with the paper's values (xi = 0.7, beta = 1, lambda_lr =
  1e-4, alpha = 0.1, closed-form phases), one run of ``t_max`` iterations; its exact history
  gives ``J_r`` and ``J_c`` after every iteration, evaluated on the true model.
* Deep: ``lexi_deep`` at the paper's values with the deep sweeps' ci network
  (``rates.deep._config("paper", ...)``), trained full batch on the exact population loss
  (``lexi_deep.PopulationBuffer``: every transition weighted by ``d^{pi_b}(s, a) P(s'|s, a)``),
  evaluated exactly at log-spaced steps up to ``deep_max``.
* Quantities, exact: violation ``max_j (J_cj - kappa_j)^+`` and suboptimality ``J_r* - J_r``
  against the exact lexicographic optimum restricted to ``Support(pi_b)``, both divided by
  the value scale ``max(r_max, c_max) / (1 - gamma)`` in the summary.
* Answer: per K and learner, ``min_t max(violation_t, subopt_t) / scale`` over the measured
  counts, and whether it is at most ``BOTH_TOL`` (then some count brings both to the
  infinite-data bound, up to that tolerance).

Outputs: ``iteration_curve.png`` (violation and suboptimality against the iteration count, one
row per K) and ``iteration_curve.json``.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from lexi_tabular import lexisafe_tabular

from . import common

log = logging.getLogger(__name__)

__all__ = ["CURVE_SIZES", "BOTH_TOL", "run", "plot", "main"]

#: ``t_max`` tabular iterations and ``deep_max`` deep updates by size.
CURVE_SIZES: dict[str, dict[str, int]] = {
    "smoke": dict(t_max=500, deep_max=50, points=8),
    "quick": dict(t_max=10**4, deep_max=1000, points=20),
    "ci": dict(t_max=316_228, deep_max=10_000, points=41),
    "thorough": dict(t_max=316_228, deep_max=100_000, points=61),
}

#: Tolerance (fraction of the value scale) for "both within the infinite-data bound".
BOTH_TOL = 1e-3


def _grid(t_max: int, points: int) -> np.ndarray:
    return np.unique(np.round(np.logspace(0, np.log10(t_max), points)).astype(int))


def _quantities(m: Any, J_r: np.ndarray, J_c: np.ndarray, J_r_star: float) -> dict[str, Any]:
    excess = np.asarray(J_c) - m.kappa
    return dict(
        violation=np.maximum(0.0, excess.max(axis=-1)),
        subopt=J_r_star - np.asarray(J_r),
    )


def _summary(q: dict[str, Any], t: np.ndarray, scale: float) -> dict[str, Any]:
    both = np.maximum(q["violation"], q["subopt"]) / scale
    i = int(np.argmin(both))
    return dict(
        min_both_over_scale=float(both[i]),
        at_iteration=int(t[i]),
        both_within=bool(both[i] <= BOTH_TOL),
        violation_at_min=float(q["violation"][i] / scale),
        subopt_at_min=float(q["subopt"][i] / scale),
        final_violation=float(q["violation"][-1] / scale),
        final_subopt=float(q["subopt"][-1] / scale),
    )


def _tabular(m: Any, pib: np.ndarray, t_max: int, grid: np.ndarray) -> dict[str, Any]:
    res = lexisafe_tabular(m, pib, n_iter=t_max)
    h = res.history
    idx = grid - 1
    rate = (h["lam"][-1] - h["lam"][-2]).tolist()  # lambda's step per iteration at the end
    return dict(t=grid, J_r=h["J_r"][idx], J_c=h["J_c"][idx], lam=h["lam"][idx], lambda_step=rate)


def _deep(m: Any, pib: np.ndarray, deep_max: int, grid: np.ndarray) -> dict[str, Any]:
    import torch

    from lexi_deep import PopulationBuffer, evaluate_tabular, train
    from proofs_check.rates import deep as rdeep
    from proofs_check.rates.sweeps import DEEP_PROFILES

    cfg = dataclasses.replace(rdeep._config("paper", m, DEEP_PROFILES["ci"], 1), full_batch=True)
    buf = PopulationBuffer(m, pib)
    trainer = train(cfg, None, 0, buffer=buf, progress=False, check_kappa=False).trainer
    batch = buf.compressed(1)
    J_r, J_c, lam = [], [], []
    want = set(int(t) for t in grid if t <= deep_max)
    done = 0
    torch.set_num_threads(1)
    for t in tqdm(range(1, deep_max + 1), desc=f"deep K={m.K}", mininterval=10, leave=False):
        trainer.update(batch)
        done = t
        if t in want:
            ev = evaluate_tabular(trainer, m)
            J_r.append(ev.J_r)
            J_c.append(np.asarray(ev.J_c))
            lam.append(trainer.lam[0].cpu().numpy().copy())
    ts = np.array(sorted(want))
    return dict(t=ts, J_r=np.array(J_r), J_c=np.array(J_c), lam=np.array(lam), steps=done)


def run(size: str, seed: int) -> dict[str, Any]:
    """The curves of the module docstring at ``size`` (``seed`` is unused: the tabular
    algorithm is deterministic and the deep run's seed is the sweeps' 0)."""
    from proofs_check.rates import deep as rdeep
    from proofs_check.rates.sweeps import DEEP_PROFILES

    sz = CURVE_SIZES[size]
    models, base, _ = rdeep._models(DEEP_PROFILES["ci"])
    scale = max(base.r_max, base.c_max) / (1.0 - base.gamma)
    out = []
    for K, m in models.items():
        pib = np.full((m.S, m.A), 1.0 / m.A)
        opt = rdeep._optimum(m, pib)
        grid = _grid(sz["t_max"], sz["points"])
        log.info("tabular K=%d: %d iterations", K, sz["t_max"])
        tab = _tabular(m, pib, sz["t_max"], grid)
        log.info("deep K=%d: %d full-batch population updates", K, sz["deep_max"])
        dp = _deep(m, pib, sz["deep_max"], grid)
        rec = dict(K=K, kappa=m.kappa.tolist(), J_r_star=opt["J_r_support"], scale=scale)
        for who, c in (("tabular", tab), ("deep", dp)):
            q = _quantities(m, c["J_r"], c["J_c"], opt["J_r_support"])
            rec[who] = dict(c, **q, summary=_summary(q, c["t"], scale))
            s = rec[who]["summary"]
            log.info(
                "%s K=%d: min over counts of max(violation, subopt)/scale = %.4f at t = %d "
                "(violation %.4f, subopt %.4f); both within %.0e: %s",
                who, K, s["min_both_over_scale"], s["at_iteration"], s["violation_at_min"],
                s["subopt_at_min"], BOTH_TOL, s["both_within"],
            )  # fmt: skip
        out.append(rec)
    return dict(
        size_parameters=sz,
        both_tol=BOTH_TOL,
        instance="proofs_check.rates.deep ci garnet, uniform behaviour, true model",
        runs=out,
    )


def plot(result: dict[str, Any], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = result["runs"]
    fig, axes = plt.subplots(len(runs), 2, figsize=(10, 3.4 * len(runs)), squeeze=False)
    for row, rec in zip(axes, runs, strict=True):
        sc = rec["scale"]
        for ax, q, name in (
            (row[0], "violation", "violation"),
            (row[1], "subopt", "suboptimality"),
        ):
            for who, style in (("tabular", "-"), ("deep", "--")):
                c = rec[who]
                ax.plot(c["t"], np.asarray(c[q]) / sc, style, marker=".", label=who)
            ax.set_xscale("log")
            ax.set_xlabel("iterations / updates")
            ax.set_ylabel(f"{name} / value scale")
            ax.set_title(f"K = {rec['K']}: {name} of the printed recipe, infinite data", fontsize=9)
            ax.axhline(0.0, color="k", lw=0.5)
            ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: Sequence[str] | None = None) -> int:
    p = common.base_parser(
        "python -m proofs_check.experiments.iteration_curve", __doc__.split("\n\n")[0]
    )
    p.set_defaults(size=None)
    args = p.parse_args(argv)
    if args.size is not None and args.size not in CURVE_SIZES:
        p.error(f"--size: one of {tuple(CURVE_SIZES)}")
    common.run_figure("iteration_curve", argv, args, run, plot)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
