"""The rate machinery: log-log exponent fits, bootstrap confidence intervals, the verdict rule,
the sample size needed for an accuracy, and the plots.

The statistical procedure, fixed before any measurement was run:

* **Measured.** For one knob ``x`` (``|D|``, ``C``, ``T = 1/(1-gamma)``, ``K``, or ``1/eps``)
  and ``n`` seeds, a matrix ``Y (n_seeds, n_x)`` of the claim's quantity; one seed is one
  independent dataset draw (nested ``|D|`` sweeps reuse it, so the seed is the unit of
  independence).
* **Fit.** The exponent ``b`` of ``mean_seeds(Y) ~ a x^b`` by ordinary least squares of
  ``log mean`` on ``log x`` (``scipy.stats.linregress``), using the points whose mean is
  positive (above ``1e-12`` of the largest mean: below that the quantity is zero to
  floating-point precision).
* **Confidence interval.** 95%, ``scipy.stats.bootstrap`` (percentile method, 999
  resamples, a fixed generator seed) resampling *seeds* with replacement and refitting.
* **Verdict rule** for an upper-bound rate claim ``quantity = O(x^p)``:
  ``inconsistent`` iff the whole CI lies above ``p`` (the quantity grows faster / decays
  slower than claimed); otherwise ``consistent`` iff the CI lies entirely below ``p`` or is
  narrower than ``W(p) = max(1/2, |p|/2)``; otherwise ``inconclusive`` (too wide to decide;
  the width is reported). If fewer than 3 points have a positive mean and the zeros are at
  the large end of a sweep whose claim is a decay (``p < 0``), the quantity vanishes faster
  than any power: ``consistent`` (reported as such); otherwise ``inconclusive``.
* **Tightness.** Next to each measured mean, the bound with its constant set to 1
  (computed by the caller) and their ratio.
* **Sample size for an accuracy** (theorem_3, corollary_1): on a geometric grid of ``|D|``,
  ``N(eps)`` is the smallest ``|D|`` from which the seed-mean error stays ``<= eps`` on
  the rest of the grid, interpolated log-linearly between the two grid points around the
  crossing; ``inf`` when the largest ``|D|`` does not reach ``eps``.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

__all__ = [
    "CONFIDENCE",
    "N_RESAMPLES",
    "BOOT_SEED",
    "Fit",
    "fit_exponent",
    "fit_statistic",
    "decide",
    "width_limit",
    "n_for_eps",
    "worst_verdict",
    "plot_fits",
    "write_rows",
    "RESULTS_DIR",
]

CONFIDENCE = 0.95
N_RESAMPLES = 999
BOOT_SEED = 20240607
ZERO_RTOL = 1e-12
RESULTS_DIR = Path(__file__).resolve().parents[1] / "results" / "rates"
ROOT = Path(__file__).resolve().parents[2]
_ORDER = {"inconsistent": 2, "inconclusive": 1, "consistent": 0}


@dataclass
class Fit:
    """One fitted exponent and its verdict against a claimed one.

    Attributes:
        name: what was fitted (family, knob, quantity, regime).
        knob: the knob's name.  claimed: the claimed exponent ``p``.
        slope: fitted exponent.  ci: 95% bootstrap CI ``(lo, hi)``.
        verdict: by the rule of the module docstring.  reason: why, in words.
        x, mean, sem: the knob values and seed-mean (standard error) of the quantity.
        bound: the bound with constant 1 at each x (NaN when not computed).
        n_seeds: seeds.  extra: anything else (regime, quantity, family, fixed knobs).
    """

    name: str
    knob: str
    claimed: float
    slope: float
    ci: tuple[float, float]
    verdict: str
    reason: str
    x: list[float]
    mean: list[float]
    sem: list[float]
    bound: list[float] = field(default_factory=list)
    n_seeds: int = 0
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def width(self) -> float:
        """CI width."""
        return float(self.ci[1] - self.ci[0])

    def figure(self) -> str:
        """One line: slope [CI] vs claimed, verdict."""
        return (
            f"{self.name}: exponent {self.slope:.3g} [{self.ci[0]:.3g}, {self.ci[1]:.3g}] in "
            f"{self.knob} vs claimed {self.claimed:g} -> {self.verdict}"
        )

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        d = asdict(self)
        d["ci"] = list(self.ci)
        d["width"] = self.width
        return d


def width_limit(p: float) -> float:
    """``W(p) = max(1/2, |p|/2)``: a CI wider than this (and straddling p) is inconclusive."""
    return max(0.5, abs(p) / 2.0)


def decide(ci: tuple[float, float], p: float) -> tuple[str, str]:
    """The verdict rule for an upper-bound claim ``O(x^p)`` (module docstring)."""
    lo, hi = ci
    if np.isnan(lo) or np.isnan(hi):
        return "inconclusive", f"CI undefined ({lo}, {hi})"
    # An infinite end (-inf: some resamples vanish faster than any power) is still a side.
    if lo > p:
        return "inconsistent", f"whole CI [{lo:.3g}, {hi:.3g}] above the claimed {p:g}"
    if hi < p:
        return "consistent", f"whole CI [{lo:.3g}, {hi:.3g}] below the claimed {p:g}"
    if np.isfinite(lo) and np.isfinite(hi) and hi - lo <= width_limit(p):
        return "consistent", f"CI [{lo:.3g}, {hi:.3g}] contains {p:g} (width {hi - lo:.3g})"
    return (
        "inconclusive",
        f"CI [{lo:.3g}, {hi:.3g}] contains {p:g} but its width {hi - lo:.3g} exceeds "
        f"{width_limit(p):g}",
    )


def _slope(x: np.ndarray, y: np.ndarray) -> float:
    return float(stats.linregress(np.log(x), np.log(y)).slope)


def fit_statistic(
    x: Sequence[float],
    Y: np.ndarray,
    statistic: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
    claimed: float,
    *,
    name: str,
    knob: str,
    bound: Sequence[float] | None = None,
    extra: dict[str, Any] | None = None,
) -> Fit:
    """The general fit: ``statistic(Y_resampled) -> (x_used, y_used)`` (positive values),
    slope of ``log y`` on ``log x`` with a seed bootstrap. ``Y`` is ``(n_seeds, ...)``."""
    Y = np.asarray(Y, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    n = Y.shape[0]
    xs, ys = statistic(Y)
    mean = Y.mean(axis=0) if Y.ndim == 2 and Y.shape[1] == x.size else np.full(x.size, np.nan)
    sem = (
        Y.std(axis=0, ddof=1) / np.sqrt(n)
        if Y.ndim == 2 and Y.shape[1] == x.size and n > 1
        else np.full(x.size, np.nan)
    )
    base = dict(
        name=name,
        knob=knob,
        claimed=float(claimed),
        x=x.tolist(),
        mean=mean.tolist(),
        sem=sem.tolist(),
        bound=[] if bound is None else [float(b) for b in bound],
        n_seeds=n,
        extra=dict(extra or {}),
    )
    if np.isnan(mean).all():  # Y is not (seeds, x): show the statistic's own values
        shown = np.full(x.size, np.nan)
        for xv, yv in zip(xs, ys, strict=True):
            shown[np.argmin(np.abs(x - xv))] = yv
        base["mean"] = shown.tolist()
    if xs.size < 3:
        nan2 = (float("nan"), float("nan"))
        return Fit(slope=float("nan"), ci=nan2, **base, **_few(xs, x, claimed))
    slope = _slope(xs, ys)

    def stat(idx: np.ndarray) -> float:
        xb, yb = statistic(Y[idx.astype(np.int64)])
        if xb.size < 2:
            return -np.inf if claimed < 0 else np.nan
        return _slope(xb, yb)

    res = stats.bootstrap(
        (np.arange(n),),
        stat,
        vectorized=False,
        n_resamples=N_RESAMPLES,
        confidence_level=CONFIDENCE,
        method="percentile",
        random_state=np.random.default_rng(BOOT_SEED),
    )
    ci = (float(res.confidence_interval.low), float(res.confidence_interval.high))
    verdict, reason = decide(ci, claimed)
    base["extra"]["n_points_fitted"] = int(xs.size)
    return Fit(slope=slope, ci=ci, verdict=verdict, reason=reason, **base)


def _few(xs: np.ndarray, x: np.ndarray, claimed: float) -> dict[str, str]:
    if claimed < 0 and (xs.size == 0 or xs.max() < x.max()):
        return {
            "verdict": "consistent",
            "reason": f"only {xs.size} points positive: the quantity is 0 (to 1e-12) at the "
            "large end, so it vanishes faster than any power",
        }
    return {"verdict": "inconclusive", "reason": f"only {xs.size} points with a positive mean"}


def _positive_means(x: np.ndarray) -> Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]:
    def statistic(Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m = Y.mean(axis=0)
        keep = m > ZERO_RTOL * max(float(np.max(np.abs(m))), 1e-300)
        return x[keep], m[keep]

    return statistic


def fit_exponent(
    x: Sequence[float],
    Y: np.ndarray,
    claimed: float,
    *,
    name: str,
    knob: str,
    bound: Sequence[float] | None = None,
    extra: dict[str, Any] | None = None,
) -> Fit:
    """Exponent of the seed-mean of ``Y (n_seeds, n_x)`` in ``x``, CI and verdict."""
    x = np.asarray(x, dtype=np.float64)
    return fit_statistic(
        x, Y, _positive_means(x), claimed, name=name, knob=knob, bound=bound, extra=extra
    )


def n_for_eps(N: Sequence[float], err: np.ndarray, eps: float) -> float:
    """Smallest ``|D|`` from which the error curve stays ``<= eps`` (log-linear interpolation).

    ``N`` increasing grid, ``err`` the seed-mean error on it. ``inf`` if ``err[-1] > eps``;
    ``N[0]`` if the whole curve is ``<= eps`` (censored at the grid's start).
    """
    N = np.asarray(N, dtype=np.float64)
    e = np.asarray(err, dtype=np.float64)
    above = np.flatnonzero(e > eps)
    if above.size == 0:
        return float(N[0])
    i = int(above[-1])
    if i == N.size - 1:
        return float("inf")
    e0, e1 = e[i], e[i + 1]
    if e1 <= 0:
        return float(N[i + 1])
    t = (np.log(e0) - np.log(eps)) / (np.log(e0) - np.log(e1))
    return float(np.exp(np.log(N[i]) + t * (np.log(N[i + 1]) - np.log(N[i]))))


def worst_verdict(verdicts: Sequence[str]) -> str:
    """``inconsistent`` > ``inconclusive`` > ``consistent`` (the headline combination)."""
    return max(verdicts, key=lambda v: _ORDER[v]) if verdicts else "inconclusive"


def write_rows(path: Path, rows: list[dict[str, Any]]) -> Path:
    """CSV of dict rows (the union of keys)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    keys: list[str] = []
    for r in rows:
        for k in r:
            if k not in keys:
                keys.append(k)
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    return path


def write_json(path: Path, obj: Any) -> Path:
    """JSON (numpy values turned into floats)."""
    path.parent.mkdir(parents=True, exist_ok=True)

    def conv(o: Any) -> Any:
        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
        raise TypeError(type(o))

    if isinstance(obj, dict) and "seconds" in obj:
        # Run time varies from run to run: kept in the returned result, not in the evidence
        # file, so a rerun with the same verdicts leaves the committed evidence unchanged.
        obj = {k: v for k, v in obj.items() if k != "seconds"}
    path.write_text(json.dumps(obj, indent=1, default=conv, allow_nan=True) + "\n")
    return path


def plot_fits(path: Path, fits: Sequence[Fit], title: str) -> Path:
    """Log-log panels: seed means with standard-error bars, the fitted line, a line of the
    claimed slope through the first point, and the bound with constant 1 where known."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(fits)
    cols = min(4, n)
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.4 * rows), squeeze=False)
    for ax, f in zip(axes.ravel(), fits, strict=False):
        x = np.asarray(f.x, dtype=float)
        y = np.asarray(f.mean, dtype=float)
        s = np.asarray(f.sem, dtype=float)
        ok = np.isfinite(y) & (y > 0)
        if ok.any():
            ax.errorbar(
                x[ok],
                y[ok],
                yerr=np.where(np.isfinite(s[ok]), s[ok], 0),
                fmt="o",
                ms=3,
                capsize=2,
                label="measured",
            )
            if np.isfinite(f.slope):
                xf = x[ok]
                a = np.exp(np.mean(np.log(y[ok]) - f.slope * np.log(xf)))
                ax.plot(xf, a * xf**f.slope, "-", label=f"fit {f.slope:.2f}")
            x0, y0 = x[ok][0], y[ok][0]
            ax.plot(x, y0 * (x / x0) ** f.claimed, "--", label=f"claimed {f.claimed:g}")
        if f.bound and np.isfinite(f.bound).any():
            ax.plot(x, f.bound, ":", label="bound, const 1")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(f.knob)
        ax.set_title(f"{f.name}\n{f.verdict} [{f.ci[0]:.2f}, {f.ci[1]:.2f}]", fontsize=7)
        ax.legend(fontsize=6)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path
