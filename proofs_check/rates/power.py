"""The power of the rate fits: how often each kind of headline fit gives the verdict it
should, on a real instance built to satisfy its claim and on one built to violate it, as a
function of the number of seeds.

The instance (the one of ``test_power.py``): a garnet (S = 8, A = 3, branching 3,
gamma = 0.8, one cost, ``rng=11``), uniform behaviour, the ``ci`` profile's ``|D|`` grid
(100 .. 100 000, 10 sizes). The quantity is the error of the data's value estimate of the
behaviour policy, ``|E_D[r] - E_{d^{pi_b}}[r]| / (1 - gamma)``, a mean of iid rows
(``|D|^-1/2`` in law), nested over ``|D|`` within a seed. The learners:

* ``eps_root``: the plug-in estimate; ``N(eps) ~ eps^-2``: the ``1/eps`` fit (claimed 2)
  should be ``consistent``;
* ``eps_quarter``: the estimate from the first ``sqrt(100 |D|)`` rows (``|D|^-1/4``):
  ``N(eps) ~ eps^-4``: the ``1/eps`` fit should be ``inconsistent``;
* ``K_lin``: at ``K`` in 1..4, the estimate from ``|D| / K`` rows: ``N(eps) ~ K``: the ``K``
  fit (claimed 1) should be ``consistent``;
* ``K_quad``: from ``|D| / K^2`` rows: ``N(eps) ~ K^2``: the ``K`` fit should be
  ``inconsistent``;
* ``T_chain_below`` / ``T_chain_at`` / ``T_chain_above``: at ``x`` in ``XT`` = 1, 1.5, 2, 3, the
  estimate from ``|D| / x^p`` rows of a dataset of that ``x``'s own, times ``x`` (an error
  ``x^(1 + p/2) |D|^-1/2``, so no single eps is reached at every ``x`` and theorem_3's chained
  ``T`` fit, ``measures._fit_T_near_tie``, is needed): ``p = 0`` gives ``N(eps) ~ x^2``, below
  the claimed 4 (``consistent``); ``p = 2`` gives ``x^4``, the claim itself (``consistent``
  only with a CI narrow enough); ``p = 4`` gives ``x^6`` (``inconsistent``).

Each fit is decided with the multiplicity allowance of the headline it stands for
(:data:`FAMILY`), as the ledger decides it.

The procedure: replication ``r`` of a seed count ``n`` draws its ``n`` datasets from
``SeedSequence([REPLICATION_ENTROPY, r, s])``, ``s < n``; the fits are
``measures._fit_eps``, ``measures._fit_knob_sc`` and ``measures._fit_T_near_tie``, the same
functions and rule as the ledger's; the power of a learner is the fraction of replications
giving its intended verdict. The design target, the conventional one: at least 80% for each
learner (with 20 replications a power of 16/20 has a binomial 95% interval of about
[0.56, 0.94], so the table separates seed counts coarsely). A
rate entry whose ``N(eps)`` fits run at a seed count below the smallest one meeting it
is read with the measured power in mind (``README.md``).

``python -m proofs_check.rates.power --reps 20 --seeds 8 24 32 64 --out DIR`` writes the
table (``power.json``) under ``DIR``.
"""

from __future__ import annotations

import argparse
import functools
import json
import logging
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from lexi_tabular import evaluate, garnet, sample_dataset

from .sweeps import PROFILES

__all__ = ["N", "KS", "INTENDED", "TARGET", "errors", "fits", "power_table", "main"]

log = logging.getLogger(__name__)

N = np.asarray(PROFILES["ci"]["N"])  # the ci |D| grid, 100 .. 100 000 (10 sizes)
KS = (1, 2, 3, 4)
XT = (1.0, 1.5, 2.0, 3.0)
REPLICATION_ENTROPY = 2026
INTENDED = {
    "eps_root": "consistent",
    "eps_quarter": "inconsistent",
    "K_lin": "consistent",
    "K_quad": "inconsistent",
    "T_chain_below": "consistent",
    "T_chain_at": "consistent",
    "T_chain_above": "inconsistent",
}
#: The size of the headline each learner's fit stands for, for the multiplicity allowance
#: (``fitting.with_multiplicity``): theorem_3's headline tests 4 near-tie fits and 7
#: fixed-instance ones (``measures.THM3_FAMILY``); corollary_1's is its one K fit.
FAMILY = {k: (1 if k.startswith("K_") else 11) for k in INTENDED}
TARGET = 0.8


@functools.cache
def _instance() -> tuple[Any, np.ndarray, float]:
    m = garnet(8, 3, 3, K=1, gamma=0.8, rng=11)
    pi = np.full((m.S, m.A), 1.0 / m.A)
    J = float(np.sum(evaluate(m, pi).occupancy * m.r)) / (1 - m.gamma)
    return m, pi, J


def _sums(rep: int, n_seeds: int, stream: int | None = None) -> list[np.ndarray]:
    """Per seed, the running sums of one dataset's rewards; ``stream`` (the knob index of a
    chained learner) gives each knob value datasets of its own."""
    m, pi, _ = _instance()
    key = [] if stream is None else [stream]
    return [
        np.cumsum(
            sample_dataset(
                m, pi, int(N[-1]), mode="iid",
                rng=np.random.default_rng(
                    np.random.SeedSequence([REPLICATION_ENTROPY, rep, s, *key])
                ),
            ).rewards
        )
        for s in range(n_seeds)
    ]  # fmt: skip


def errors(sums: Sequence[np.ndarray], rows=lambda n: n) -> np.ndarray:
    """``(seeds, |N|)``: the estimate's error at each ``|D|`` using ``rows(|D|)`` rows."""
    m, _, J = _instance()
    out = np.empty((len(sums), N.size))
    for s, c in enumerate(sums):
        for k, n in enumerate(N):
            r = max(int(rows(n)), 1)
            out[s, k] = abs(c[r - 1] / r / (1 - m.gamma) - J)
    return out


class _Sweep:
    """The two attributes ``measures._fit_eps`` / ``_fit_knob_sc`` read of a sweep."""

    def __init__(self, knob: str, values: Sequence[float]):
        self.name = "power"
        self.N = N
        self.settings = [type("V", (), {"knob": knob, "value": v})() for v in values]


def fits(rep: int, n_seeds: int) -> dict[str, Any]:
    """The learners' fits (module docstring) on replication ``rep``'s datasets, each with
    the multiplicity allowance of the headline it stands for (:data:`FAMILY`)."""
    from .fitting import with_multiplicity
    from .measures import _fit_eps, _fit_knob_sc, _fit_T_near_tie
    from .sweeps import NearTie

    sums = _sums(rep, n_seeds)
    sw, swk = _Sweep("-", [0]), _Sweep("K", KS)
    root = errors(sums)
    quarter = errors(sums, lambda n: np.sqrt(100.0 * n))

    def by_k(power: float) -> np.ndarray:
        return np.stack([errors(sums, lambda n, K=K: n / K**power) for K in KS], axis=1)

    lin, quad = by_k(1.0), by_k(2.0)

    # the near-tie families at each T have datasets of their own: so do the chained learners
    per_x = [_sums(rep, n_seeds, stream=k + 1) for k in range(len(XT))]

    def chained(power: float) -> Any:
        nts = [
            NearTie(f"power_T{x:g}", "D", N.astype(float), (1.0,),
                    (x * errors(per_x[k], lambda n, x=x: n / x**power))[:, None, :],
                    np.full(N.size, np.nan), [], {"C": 1.0, "T": x}, 0.0)
            for k, x in enumerate(XT)
        ]  # fmt: skip
        return _fit_T_near_tie(nts, f"x |D|/x^{power:g} rows")

    out = {
        "eps_root": _fit_eps(sw, lambda _: root[:, None, :], "plug-in", "power", i=0),
        "eps_quarter": _fit_eps(sw, lambda _: quarter[:, None, :], "quarter-rate", "power", i=0),
        "K_lin": _fit_knob_sc(swk, lambda _: lin, "|D|/K rows", "power", 1.0, list(KS)),
        "K_quad": _fit_knob_sc(swk, lambda _: quad, "|D|/K^2 rows", "power", 1.0, list(KS)),
        "T_chain_below": chained(0.0),
        "T_chain_at": chained(2.0),
        "T_chain_above": chained(4.0),
    }
    return {k: with_multiplicity([f], family_size=FAMILY[k])[0] for k, f in out.items()}


def power_table(seeds: Sequence[int], reps: int) -> dict[str, Any]:
    """Per seed count: each learner's verdict counts over ``reps`` replications and its
    power (the fraction with the intended verdict); ``meets_target`` when all of them reach
    :data:`TARGET`; ``smallest_meeting_target`` over the counts given (``None`` if none)."""
    seeds = sorted({int(n) for n in seeds})
    table: dict[str, Any] = {}
    for n in seeds:
        t0 = time.perf_counter()
        counts: dict[str, dict[str, int]] = {k: {} for k in INTENDED}
        for r in range(reps):
            for k, f in fits(r, int(n)).items():
                counts[k][f.verdict] = counts[k].get(f.verdict, 0) + 1
        powers = {k: counts[k].get(v, 0) / reps for k, v in INTENDED.items()}
        table[str(n)] = dict(
            counts=counts,
            power=powers,
            meets_target=all(p >= TARGET for p in powers.values()),
            seconds=time.perf_counter() - t0,
        )
        log.info("power at %d seeds over %d replications: %s", n, reps, powers)
    ok = [int(n) for n in seeds if table[str(n)]["meets_target"]]
    by_learner = {
        k: next((int(n) for n in seeds if table[str(n)]["power"][k] >= TARGET), None)
        for k in INTENDED
    }
    return dict(
        intended=INTENDED,
        family=FAMILY,
        target=TARGET,
        reps=reps,
        seeds=[int(n) for n in seeds],
        table=table,
        smallest_meeting_target=min(ok) if ok else None,
        smallest_by_learner=by_learner,
    )


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m proofs_check.rates.power",
        description="Power of the rate fits by seed count (module docstring).",
    )
    ap.add_argument("--reps", type=int, default=20, help="replications per seed count")
    ap.add_argument("--seeds", type=int, nargs="+", default=[8, 24, 32, 64])
    ap.add_argument("--out", type=Path, required=True, help="folder for power.json")
    a = ap.parse_args(argv)
    if a.reps < 1 or any(s < 2 for s in a.seeds):
        ap.error("--reps must be >= 1 and every --seeds value >= 2")
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    res = power_table(a.seeds, a.reps)
    res["command"] = (
        f"python -m proofs_check.rates.power --reps {a.reps} --seeds "
        + " ".join(map(str, a.seeds)) + " --out DIR"
    )  # fmt: skip
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "power.json").write_text(json.dumps(res, indent=1) + "\n")
    print(f"power.json written to {a.out}; smallest seed count meeting the {TARGET:.0%} target: "
          f"{res['smallest_meeting_target']}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
