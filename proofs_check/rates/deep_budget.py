"""The update budget of a deep regime, chosen by its regression gate.

``deep.deep_sweep`` reports the approximation term (deep minus tabular on the same data)
only as trusted when the gate passes: at the smallest ``|D|`` the seed mean of the largest
return difference between the deep policy and the exact tabular algorithm, over the value
scale, is at most ``regression_tol`` (0.05). The gate checks that the optimiser has
converged; it is not a claim. The budget rule, fixed before the ladder was run: on the
ladder of update counts given (default 1200, 2400, 4800), each run with the profile's
sweep unchanged except the regime's ``steps`` and, for the corrected regime, its
``phase_steps`` and ``beta_anneal_steps`` scaled by the same factor, the profile's budget is
the smallest count at which the gate passes at every ``K``; none: the regime's
approximation term stays labelled not trusted.

    python -m proofs_check.rates.deep_budget --regime corrected --steps 1200 2400 4800 \\
        --out DIR

writes ``deep_budget_<regime>.json`` (the gate per ``K`` and count, the seconds, the count
chosen by the rule) under ``DIR``.
"""

from __future__ import annotations

import argparse
import copy
import json
import logging
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .deep import REGIMES, deep_sweep
from .sweeps import DEEP_PROFILES

__all__ = ["ladder", "main"]

log = logging.getLogger(__name__)


def _scaled(profile: str, regime: str, steps: int) -> str:
    """Register a copy of ``DEEP_PROFILES[profile]`` with ``regime`` at ``steps`` updates
    (corrected: its phase and annealing lengths scaled alike); return its name."""
    base = DEEP_PROFILES[profile]
    prof = copy.deepcopy(base)
    f = steps / base["steps"][regime]
    prof["steps"] = dict(base["steps"], **{regime: int(steps)})
    if regime == "corrected":
        c = prof["corrected"]
        c["phase_steps"] = round(c["phase_steps"] * f)
        c["beta_anneal_steps"] = round(c["beta_anneal_steps"] * f)
    name = f"{profile}:{regime}={steps}"
    DEEP_PROFILES[name] = prof
    return name


def ladder(profile: str, regime: str, steps: Sequence[int]) -> dict[str, Any]:
    """The gate at each update count of ``steps`` (module docstring) and the count chosen."""
    if regime not in REGIMES:
        raise ValueError(f"regime = {regime!r}: expected one of {REGIMES}")
    rows = []
    for n in sorted(int(s) for s in steps):
        t0 = time.perf_counter()
        sw = deep_sweep(_scaled(profile, regime, n), (regime,))
        gate = {k: v for k, v in sw["regression"].items() if k.startswith(regime)}
        rows.append(
            dict(
                steps=n,
                gate=gate,
                passed=all(g["passed"] for g in gate.values()),
                seconds=time.perf_counter() - t0,
            )
        )
        log.info("%s at %d updates: %s", regime, n,
                 {k: round(g["mean_over_scale"], 4) for k, g in gate.items()})  # fmt: skip
    from lexi_deep.device import platform_fingerprint

    chosen = next((r["steps"] for r in rows if r["passed"]), None)
    return dict(profile=profile, regime=regime, ladder=rows, chosen=chosen,
                platform=platform_fingerprint())  # fmt: skip


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m proofs_check.rates.deep_budget",
        description="The update budget of a deep regime by its regression gate.",
    )
    names = sorted(k for k in DEEP_PROFILES if ":" not in k)
    ap.add_argument("--profile", default="ci", choices=names)
    ap.add_argument("--regime", default="corrected", choices=REGIMES)
    ap.add_argument("--steps", type=int, nargs="+", default=[1200, 2400, 4800])
    ap.add_argument("--out", type=Path, required=True, help="folder for the JSON")
    a = ap.parse_args(argv)
    if any(s < 1 for s in a.steps):
        ap.error("--steps must be positive")
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    res = ladder(a.profile, a.regime, a.steps)
    res["command"] = (
        f"python -m proofs_check.rates.deep_budget --profile {a.profile} --regime {a.regime} "
        f"--steps {' '.join(map(str, a.steps))} --out DIR"
    )
    a.out.mkdir(parents=True, exist_ok=True)
    path = a.out / f"deep_budget_{a.regime}.json"
    path.write_text(json.dumps(res, indent=1) + "\n")
    print(f"{path} written; update count chosen by the gate rule: {res['chosen']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
