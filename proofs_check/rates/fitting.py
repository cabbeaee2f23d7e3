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
import io
import json
import textwrap
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from ..outputs import TRACKED_RESULTS, atomic_write_text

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
#: The tracked rate results (``proofs_check/results/rates``); a run writes under
#: ``outputs.results_dir() / "rates"`` (``proofs_check.outputs``).
RESULTS_DIR = TRACKED_RESULTS / "rates"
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

    ci, note = bootstrap_ci(n, stat)
    verdict, reason = decide(ci, claimed)
    base["extra"]["n_points_fitted"] = int(xs.size)
    if note:
        base["extra"]["bootstrap"] = note
        if "undefined" in note:
            reason = note
    return Fit(slope=slope, ci=ci, verdict=verdict, reason=reason, **base)


def bootstrap_ci(
    n: int, stat: Callable[[np.ndarray], float]
) -> tuple[tuple[float, float], str | None]:
    """The 95% percentile-bootstrap CI of ``stat(seed indices)`` over ``N_RESAMPLES``
    resamples of the ``n`` seeds, and a note on degenerate resamples (or ``None``).

    The draws and quantiles are those of ``scipy.stats.bootstrap(method="percentile",
    random_state=default_rng(BOOT_SEED))`` (one ``integers(0, n, (N_RESAMPLES, n))`` draw,
    ``scipy.stats.quantile``), computed here so that the degenerate cases are decided rather
    than warned about: a resample in which fewer than 2 points stay positive has slope
    ``-inf`` for a decay claim (it vanishes faster than any power; a legitimate end of the
    CI, counted in the note) and an undefined slope otherwise, in which case the CI is not
    computed, ``(nan, nan)``, and the note says in how many resamples."""
    rng = np.random.default_rng(BOOT_SEED)
    idx = rng.integers(0, n, size=(N_RESAMPLES, n), dtype=np.int64)
    theta = np.array([stat(i) for i in idx], dtype=np.float64)
    undefined = int(np.isnan(theta).sum())
    if undefined:
        return (float("nan"), float("nan")), (
            f"CI undefined: in {undefined} of {N_RESAMPLES} bootstrap resamples fewer than 2 "
            "points are positive, so the slope is undefined there"
        )
    alpha = (1.0 - CONFIDENCE) / 2.0
    lo, hi = stats.quantile(theta, np.array([alpha, 1.0 - alpha]))
    vanishing = int(np.isneginf(theta).sum())
    note = (
        f"in {vanishing} of {N_RESAMPLES} bootstrap resamples fewer than 2 points stay "
        "positive: the quantity vanishes faster than any power there (slope -inf)"
        if vanishing
        else None
    )
    return (float(lo), float(hi)), note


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
    """CSV of dict rows (the union of keys), written atomically."""
    keys: list[str] = []
    for r in rows:
        for k in r:
            if k not in keys:
                keys.append(k)
    buf = io.StringIO(newline="")
    w = csv.DictWriter(buf, fieldnames=keys)
    w.writeheader()
    w.writerows(rows)
    return atomic_write_text(path, buf.getvalue())


def write_json(path: Path, obj: Any) -> Path:
    """JSON (numpy values turned into floats), written atomically; the keys ``seconds`` and
    ``written`` (where this run put its files) stay out of the file."""

    def conv(o: Any) -> Any:
        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
        raise TypeError(type(o))

    if isinstance(obj, dict):
        # Run time and this run's output paths vary from run to run: kept in the returned
        # result, not in the evidence file, so a rerun with the same verdicts writes the same
        # bytes as the committed evidence.
        obj = {k: v for k, v in obj.items() if k not in ("seconds", "written")}
    return atomic_write_text(path, json.dumps(obj, indent=1, default=conv, allow_nan=True) + "\n")


VERDICT_COLOURS = {
    "consistent": "#1a7f37",
    "inconsistent": "#cf222e",
    "inconclusive": "#6e7781",
    "holds": "#1a7f37",
    "refuted": "#cf222e",
}
#: Text size (points) of every label, title, tick and legend in the figures.
FONT = 10
_ROLE_NAMES = {
    "headline": "headline",
    "paper_estimation": "paper regime, estimation",
    "supplementary": "supplementary",
}


def fit_from_dict(d: dict[str, Any]) -> Fit:
    """A :class:`Fit` from its ``as_dict()`` record in an evidence JSON (extra keys such
    as ``role`` and ``width`` are dropped)."""
    names = {f for f in Fit.__dataclass_fields__}
    kw = {k: v for k, v in d.items() if k in names}
    kw["ci"] = tuple(float(v) for v in kw["ci"])
    return Fit(**kw)


def _log_ticks(ax: Any, x: np.ndarray) -> None:
    """Log x axis whose labels never overlap: the knob values themselves when the range
    is under two decades, else decades only (no minor labels)."""
    from matplotlib.ticker import FixedLocator, FuncFormatter, LogLocator, NullFormatter

    ax.set_xscale("log")
    xs = np.unique(x[np.isfinite(x) & (x > 0)])
    ax.xaxis.set_minor_formatter(NullFormatter())
    if xs.size and xs.max() / xs.min() < 100:
        shown = xs if xs.size <= 6 else xs[:: int(np.ceil(xs.size / 6))]
        ax.xaxis.set_major_locator(FixedLocator(shown))
        ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:.3g}"))
    else:
        ax.xaxis.set_major_locator(LogLocator(base=10, numticks=6))


def _anchor(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """The geometric centre of the points (where the fitted and claimed lines cross)."""
    return float(np.exp(np.mean(np.log(x)))), float(np.exp(np.mean(np.log(y))))


def _through(x: np.ndarray, centre: tuple[float, float], slope: float) -> np.ndarray:
    return centre[1] * (x / centre[0]) ** slope


def draw_fit(ax: Any, f: Fit, *, role: str | None = None, width: int = 52) -> set[str]:
    """One log-log panel of ``f`` on ``ax``: seed means with standard-error bars, the fitted
    line with its 95% CI of slopes as a band, a line of the *claimed* slope through the same
    centre, and the bound with constant 1 where known. The y range is set by the data and
    the lines, so error bars that reach below it are clipped at the axis (a bar reaching
    zero would otherwise stretch a log axis down to 1e-18). Returns the names of the drawn
    elements (for one shared legend)."""
    drawn: set[str] = set()
    x = np.asarray(f.x, dtype=float)
    y = np.asarray(f.mean, dtype=float)
    n = min(x.size, y.size)
    x, y = x[:n], y[:n]
    s = np.asarray(f.sem, dtype=float)[:n] if len(f.sem) >= n else np.full(n, np.nan)
    ok = np.isfinite(x) & (x > 0) & np.isfinite(y) & (y > 0)
    head = (f"[{_ROLE_NAMES.get(role, role)}] " if role else "") + f.name
    title = textwrap.fill(head, width)
    lo, hi = f.ci
    title += f"\n{f.verdict}: slope {f.slope:.3g}, CI [{lo:.3g}, {hi:.3g}], claimed {f.claimed:g}"
    ax.set_title(title, fontsize=FONT, color=VERDICT_COLOURS.get(f.verdict, "black"))
    ax.tick_params(labelsize=FONT)
    ax.set_xlabel(f.knob, fontsize=FONT)
    quantity = str(f.extra.get("quantity", "quantity"))
    if "N(eps)" in f.name:  # sample-complexity fits: y is the |D| needed for accuracy eps
        quantity = f"N(eps): |D| needed for {quantity} <= eps"
    ax.set_ylabel(textwrap.fill(quantity, 40), fontsize=FONT)
    if not ok.any():
        ax.set_xticks([])
        ax.set_yticks([])
        ax.text(
            0.5,
            0.5,
            textwrap.fill(f"nothing to plot: {f.reason}", 34),
            ha="center",
            va="center",
            fontsize=FONT,
            transform=ax.transAxes,
        )
        return drawn
    xo, yo = x[ok], y[ok]
    shown = [yo]
    centre = _anchor(xo, yo)
    xl = np.geomspace(xo.min(), xo.max(), 50) if xo.size > 1 else xo
    if np.isfinite(f.slope):
        # the fitted line through the points' centre (OLS of log y on log x passes there)
        yf = _through(xl, centre, f.slope)
        ax.plot(xl, yf, "-", color="C1", lw=1.6, zorder=3, gid="fit")
        shown.append(yf)
        drawn.add("fit")
        if np.isfinite(lo) and np.isfinite(hi) and xo.size > 1:
            a, b = _through(xl, centre, lo), _through(xl, centre, hi)
            ax.fill_between(xl, np.minimum(a, b), np.maximum(a, b), color="C1", alpha=0.18, lw=0)
            drawn.add("ci")
    yc = _through(xl, centre, f.claimed)
    ax.plot(xl, yc, "--", color="C2", lw=1.6, zorder=3, gid="claimed")
    shown.append(yc)
    drawn.add("claimed")
    bound = np.asarray(f.bound, dtype=float)[:n] if len(f.bound) >= n else np.array([])
    if bound.size and np.isfinite(bound).any():
        okb = np.isfinite(bound) & (bound > 0)
        ax.plot(x[okb], bound[okb], ":", color="C3", lw=1.6, gid="bound")
        shown.append(bound[okb])
        drawn.add("bound")
    # y range: the data and the fit, widened to show the reference lines, but by at most
    # three decades each way (a claimed slope over many decades would flatten the data).
    core = np.concatenate([np.ravel(v) for v in shown[:2]])
    core = core[np.isfinite(core) & (core > 0)]
    vals = np.concatenate([np.ravel(v) for v in shown])
    vals = vals[np.isfinite(vals) & (vals > 0)]
    ylo = max(vals.min(), core.min() / 1e3) / 2.0
    yhi = min(vals.max(), core.max() * 1e3) * 2.0
    err = np.where(np.isfinite(s[ok]), s[ok], 0.0)
    if err.any():
        drawn.add("sem")
        if ((yo - err) < ylo).any():
            drawn.add("clipped")
    ax.errorbar(
        xo,
        yo,
        yerr=err if err.any() else None,
        fmt="o",
        ms=4,
        capsize=2.5,
        color="C0",
        zorder=4,
        gid="measured",
    )
    drawn.add("measured")
    if "N(eps)" in f.name:
        drawn.add("neps")
    ax.set_yscale("log")
    ax.set_ylim(ylo, yhi)
    _log_ticks(ax, x)
    ax.set_xlim(xo.min() / 1.25, xo.max() * 1.25)
    return drawn


def _legend_handles(drawn: set[str]) -> tuple[list[Any], list[str]]:
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    spec = [
        ("measured", Line2D([], [], color="C0", marker="o", ls="", ms=5), "seed mean"),
        ("sem", Line2D([], [], color="C0", marker="|", ls="", ms=9), "± 1 s.e. over seeds"),
        ("fit", Line2D([], [], color="C1", lw=1.6), "fitted slope (log-log OLS)"),
        ("ci", Patch(color="C1", alpha=0.18), "95% bootstrap CI of the slope"),
        ("claimed", Line2D([], [], color="C2", ls="--", lw=1.6), "claimed slope"),
        ("bound", Line2D([], [], color="C3", ls=":", lw=1.6), "the bound with constant 1"),
    ]
    handles = [h for key, h, _ in spec if key in drawn]
    labels = [t for key, _, t in spec if key in drawn]
    if "clipped" in drawn:
        labels[labels.index("± 1 s.e. over seeds")] += " (clipped at the axis)"
    if "neps" in drawn:
        labels[labels.index("seed mean")] = (
            "seed mean (N(eps) panels: N(eps) of the seed-mean curve)"
        )
    return handles, labels


def shared_legend(owner: Any, drawn: set[str]) -> None:
    """One legend for the ``drawn`` roles below ``owner`` (a figure or subfigure), if any."""
    handles, labels = _legend_handles(drawn)
    if handles:
        owner.legend(
            handles,
            labels,
            loc="outside lower center",
            ncols=min(3, len(handles)),
            fontsize=FONT,
            frameon=False,
        )


def plot_fits(
    path: Path,
    fits: Sequence[Fit],
    title: str,
    *,
    roles: Sequence[str] | None = None,
    cols: int = 4,
) -> Path:
    """Log-log panels (:func:`draw_fit`), ``cols`` per row, one legend for all of them
    below, the title above; every text at :data:`FONT` points. Written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(fits)
    cols = max(1, min(cols, n))
    rows = int(np.ceil(n / cols)) if n else 1
    fig = plt.figure(figsize=(5.0 * cols, 4.3 * rows + 1.2), layout="constrained")
    axes = np.atleast_1d(fig.subplots(rows, cols, squeeze=False)).ravel()
    drawn: set[str] = set()
    for k, (ax, f) in enumerate(zip(axes, fits, strict=False)):
        drawn |= draw_fit(ax, f, role=None if roles is None else roles[k])
    for ax in axes[n:]:
        ax.axis("off")
    fig.suptitle(textwrap.fill(title, 45 * cols), fontsize=FONT + 2)
    shared_legend(fig, drawn)
    return save_figure(fig, path)


def save_figure(fig: Any, path: Path, dpi: int = 100) -> Path:
    """``fig`` as a PNG at ``path`` (atomically: other processes never see half a file),
    then closed."""
    import matplotlib.pyplot as plt

    from ..outputs import atomic_write_bytes

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, metadata={"Software": None})
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())
