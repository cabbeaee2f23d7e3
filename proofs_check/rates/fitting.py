"""The rate machinery: log-log exponent fits, bootstrap confidence intervals, the verdict rule,
the sample size needed for an accuracy, and the plots.

The statistical procedure (rule v3; its earlier versions, and the verdicts that changed
between them, are in ``proofs_check/README.md``):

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
* **Verdict rule** (rule v3, :data:`RULE_STEPS`) for an upper-bound rate claim
  ``quantity = O(x^p)``, its steps applied in this order, the first that decides giving the
  verdict:

  0. *Too few points*: with fewer than 3 points of positive mean there is no exponent. If
     the zeros are at the large end of a sweep whose claim is a decay (``p < 0``), the
     quantity vanishes faster than any power: ``consistent`` (reported as such, with the
     positive points named; "zero at every point" when none is positive); otherwise
     ``inconclusive``. A CI left undefined by the bootstrap (resamples with fewer than 2
     positive points where the claim is not a decay) is ``inconclusive``.
  1. *Floor* (a decay claim, ``p < 0``, in ``|D|``): the last decade of the grid (the points
     with ``x >= x_max / 10``) holds at least :data:`FLOOR_MIN_POINTS` = 3 points, its
     slope's CI lies entirely above ``p / 2`` (the quantity decays at less than half the
     claimed rate there: "not decaying") and the statistic at ``x_max`` exceeds
     :data:`FLOOR_NOISE_SE` bootstrap standard deviations ("above the noise"):
     ``inconsistent``, with the floor's size in units of the bound with constant 1 at
     ``x_max`` (``extra["floor"]``; a last decade of fewer points is reported there with
     ``n_points`` and never flags).
  2. *Wrong side*: the whole CI lies above ``p`` (the quantity grows faster / decays slower
     than claimed): ``inconsistent``, whatever step 3 would say (its diagnostic is still
     reported).
  3. *Lack of fit* (at least 4 positive points): the slopes of the lower and the upper half
     of the points (by ``x``; the middle point in both when their number is odd) differ by
     more than :data:`LACK_OF_FIT_CHANGE` and the CI of their difference excludes 0: the
     curve is not one power law over the range, ``inconclusive`` (both slopes reported,
     ``extra["lack_of_fit"]``).
  4. *The CI decides the rest*: ``consistent`` iff the whole CI lies below ``p``, or it
     contains ``p`` with half-width at most :data:`HALF_WIDTH` = 0.15 on an exponent of the
     error itself (in ``|D|``, ``C``, ``T``); otherwise ``inconclusive`` (too wide to
     decide; the width is reported). Sample-complexity exponents carry the same precision
     transported to ``N(eps)``: the error ``~ N^b`` gives ``N(eps) ~ eps^(1/b)``, so a
     half-width ``h`` on ``b = -1/2`` is ``h / b^2 = 4 h`` = 0.6 on the ``1/eps`` exponent
     (:func:`sample_complexity_half_width`), and ``N ~ x^(-a/b)`` for an error
     ``~ x^a N^b`` makes it ``h / |b|`` = 0.3 on the ``T`` and ``K`` exponents of
     ``N(eps)``.

  The rule reads a *local* exponent over the measured range: a quantity that is
  ``O(x^p)`` only asymptotically, whose local exponent over the range is shallower than
  ``p`` with a tight CI, comes out ``inconsistent``.

  *Multiplicity* (:func:`with_multiplicity`): where a headline is the worst of ``m`` fits, a
  fit counts ``inconsistent`` there only if it still is with every CI of its rule at level
  ``1 - 0.05 / m`` (Bonferroni; the bootstrap redrawn with enough resamples for that
  quantile), so the chance that a true claim's headline comes out ``inconsistent`` stays at
  most 5%; a fit that is ``inconsistent`` at 95% only enters as ``inconclusive``.
* **Tightness.** Next to each measured mean, the bound with its constant set to 1
  (computed by the caller) and their ratio.
* **Sample size for an accuracy** (theorem_3, corollary_1): on a geometric grid of ``|D|``,
  ``N(eps)`` is the smallest ``|D|`` from which the seed-mean error stays ``<= eps`` on
  the rest of the grid, interpolated log-linearly between the two grid points around the
  crossing; ``inf`` when the largest ``|D|`` does not reach ``eps``. How much power each
  kind of ``N(eps)`` fit has at a seed count is measured by ``proofs_check.rates.power``
  (the fraction of replications giving the intended verdict on learners built to satisfy
  and to violate the claim): corollary_1's ``K_seeds`` is the smallest count of its table at
  which both ``K`` learners reach 80%; the near-tie seeds (32) predate the table, which
  reports their power; the fixed-instance and paper-regime fits run at the profile's seeds.
"""

from __future__ import annotations

import csv
import functools
import io
import json
import textwrap
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from ..outputs import TRACKED_RESULTS, atomic_write_text, output_path, rel_path

__all__ = [
    "CONFIDENCE",
    "N_RESAMPLES",
    "BOOT_SEED",
    "Fit",
    "fit_exponent",
    "fit_statistic",
    "fit_n_eps",
    "decide",
    "width_limit",
    "half_width_limit",
    "sample_complexity_half_width",
    "with_multiplicity",
    "bootstrap_draws",
    "RULE",
    "n_for_eps",
    "worst_verdict",
    "plot_fits",
    "draw_fit",
    "has_points",
    "panel_title",
    "left_out_text",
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
        """One line: slope [CI] vs claimed, verdict (and the floor's size, or the lack of
        fit, when the rule decided by them)."""
        if not np.isfinite(self.slope):  # too few positive points: no exponent to show
            return (
                f"{self.name}: no exponent in {self.knob} (claimed {self.claimed:g}) -> "
                f"{self.verdict} ({self.reason})"
            )
        line = (
            f"{self.name}: exponent {self.slope:.3g} [{self.ci[0]:.3g}, {self.ci[1]:.3g}] in "
            f"{self.knob} vs claimed {self.claimed:g} -> {self.verdict}"
        )
        fl = self.extra.get("floor") or {}
        if fl.get("flagged"):
            size = fl.get("in_bound_units")
            line += f" (floor {fl['value_at_max']:.3g}" + (
                f" = {size:.3g} x the bound with constant 1)" if size is not None else ")"
            )
        elif (self.extra.get("lack_of_fit") or {}).get("flagged") and self.verdict != (
            "inconsistent"
        ):  # an inconsistent CI decides before the lack of fit (rule step 2)
            line += f" (lack of fit: slope change {self.extra['lack_of_fit']['change']:.3g})"
        return line

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        d = asdict(self)
        d["ci"] = list(self.ci)
        d["width"] = self.width
        return d


#: The verdict rule's version and constants (module docstring).
RULE_VERSION = 3
HALF_WIDTH = 0.15
LACK_OF_FIT_CHANGE = 0.3
FLOOR_RATE_FRACTION = 0.5
FLOOR_NOISE_SE = 2.0
FLOOR_MIN_POINTS = 3
#: The steps of the verdict rule, in the order they are applied (module docstring).
RULE_STEPS = (
    "too few points: fewer than 3 with a positive mean -> no exponent; consistent for a decay "
    "claim whose zeros are at the large end, else inconclusive",
    f"floor (decay claims in |D|): at least {FLOOR_MIN_POINTS} points in the last decade, "
    f"their slope's CI above p/2 and the value at the largest |D| above {FLOOR_NOISE_SE:g} "
    "bootstrap s.d. -> inconsistent, floor in units of the bound with constant 1",
    "wrong side: the 95% seed-bootstrap CI of the log-log slope entirely above p -> "
    "inconsistent, whatever the lack-of-fit test says",
    f"lack of fit: lower- and upper-half slopes differ by > {LACK_OF_FIT_CHANGE:g} with a CI "
    "excluding 0 -> inconclusive",
    f"the CI below p, or containing p with half-width <= {HALF_WIDTH:g} (N(eps) exponents: the "
    "same precision transported, 0.6 in 1/eps, 0.3 in T and K) -> consistent, else "
    "inconclusive",
)
RULE = (
    f"rule v{RULE_VERSION} (proofs_check.rates.fitting), steps in order: "
    + "; ".join(f"{i}. {step}" for i, step in enumerate(RULE_STEPS))
    + "; headlines: an inconsistent fit counts only at the Bonferroni level 1 - 0.05/m"
)


def half_width_limit(p: float) -> float:
    """:data:`HALF_WIDTH`: the largest CI half-width that decides a CI containing ``p`` on an
    exponent of the error itself (``sample_complexity_half_width`` for ``N(eps)``)."""
    return HALF_WIDTH


def sample_complexity_half_width(knob: str, error_exponent: float = -0.5) -> float:
    """The half-width limit of an ``N(eps)`` exponent (module docstring): ``0.15 / b^2`` in
    ``1/eps`` (0.6 at ``b = -1/2``), ``0.15 / |b|`` in any other knob (0.3)."""
    b = abs(error_exponent)
    return HALF_WIDTH / b**2 if knob == "1/eps" else HALF_WIDTH / b


def width_limit(p: float) -> float:
    """``2 half_width_limit(p)``: a CI wider than this (and straddling p) is inconclusive."""
    return 2.0 * half_width_limit(p)


def decide(ci: tuple[float, float], p: float, half_width: float | None = None) -> tuple[str, str]:
    """The CI's verdict for an upper-bound claim ``O(x^p)``: steps 2 and 4 of the verdict rule
    (module docstring); ``half_width`` default :func:`half_width_limit`."""
    hw = half_width_limit(p) if half_width is None else float(half_width)
    lo, hi = ci
    if np.isnan(lo) or np.isnan(hi):
        return "inconclusive", f"CI undefined ({lo}, {hi})"
    # An infinite end (-inf: some resamples vanish faster than any power) is still a side.
    if lo > p:
        return "inconsistent", f"whole CI [{lo:.3g}, {hi:.3g}] above the claimed {p:g}"
    if hi < p:
        return "consistent", f"whole CI [{lo:.3g}, {hi:.3g}] below the claimed {p:g}"
    if np.isfinite(lo) and np.isfinite(hi) and (hi - lo) / 2 <= hw:
        return "consistent", (
            f"CI [{lo:.3g}, {hi:.3g}] contains {p:g} (half-width {(hi - lo) / 2:.3g} <= {hw:g})"
        )
    return (
        "inconclusive",
        f"CI [{lo:.3g}, {hi:.3g}] contains {p:g} but its half-width {(hi - lo) / 2:.3g} exceeds "
        f"{hw:g}",
    )


def _slope(x: np.ndarray, y: np.ndarray) -> float:
    """The OLS slope of ``log y`` on ``log x`` (``scipy.stats.linregress``'s, in closed form:
    it runs once per bootstrap resample and per diagnostic)."""
    lx, ly = np.log(x), np.log(y)
    dx = lx - lx.mean()
    return float(np.dot(dx, ly - ly.mean()) / np.dot(dx, dx))


def _halves(xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Masks of the lower and upper half of the sorted ``xs`` (the middle one in both)."""
    n = xs.size
    order = np.argsort(xs)
    lo, hi = np.zeros(n, bool), np.zeros(n, bool)
    lo[order[: (n + 1) // 2]] = True
    hi[order[n // 2 :]] = True
    return lo, hi


def _diagnostics(
    xs: np.ndarray, ys: np.ndarray, x_max: float, claimed: float
) -> tuple[float, float, float]:
    """(last-decade slope, upper-half minus lower-half slope, value at ``x_max``) of one
    statistic's points; NaN where undefined (-inf for a vanishing decay's last decade)."""
    order = np.argsort(xs)
    xs, ys = xs[order], ys[order]
    last = xs >= x_max / 10.0
    if last.sum() >= 2 and xs.max() == x_max:
        s_last = _slope(xs[last], ys[last])
    else:
        s_last = -np.inf if claimed < 0 else np.nan
    if xs.size >= 4:
        lo, hi = _halves(xs)
        change = _slope(xs[hi], ys[hi]) - _slope(xs[lo], ys[lo])
    else:
        change = np.nan
    y_end = float(ys[-1]) if xs.size and xs[-1] == x_max else 0.0
    return float(s_last), float(change), y_end


def _quantiles(theta: np.ndarray, level: float) -> tuple[float, float]:
    a = (1.0 - level) / 2.0
    lo, hi = stats.quantile(theta, np.array([a, 1.0 - a]))
    return float(lo), float(hi)


def _resamples(level: float) -> int:
    """Resamples for a percentile CI at ``level``: 999 at 95%, else enough that each tail
    holds at least 10 draws."""
    if level <= CONFIDENCE:
        return N_RESAMPLES
    return max(N_RESAMPLES, int(np.ceil(20.0 / (1.0 - level))) - 1)


def _apply_rule(
    f: Fit,
    theta: np.ndarray,
    diag: np.ndarray,
    diag_full: tuple[float, float, float],
    level: float,
    floor: bool,
    n_last: int,
) -> None:
    """Steps 1-4 of the verdict rule on a fit whose bootstrap draws are ``theta`` (slopes)
    and ``diag`` (``(R, 3)``: :func:`_diagnostics` per resample), CIs at ``level``;
    ``n_last``: the fitted points in the last decade of the grid."""
    p = f.claimed
    s_last, change, y_end = diag_full
    ci = f.ci if level <= CONFIDENCE else _bootstrap_quantiles(theta, level)
    lof: dict[str, Any] = {}
    if np.isfinite(change):
        d = diag[:, 1][np.isfinite(diag[:, 1])]
        c_lo, c_hi = _quantiles(d, level) if d.size > 10 else (np.nan, np.nan)
        flagged = bool(abs(change) > LACK_OF_FIT_CHANGE and (c_lo > 0 or c_hi < 0))
        lof = dict(change=change, ci=[c_lo, c_hi], flagged=flagged)
        f.extra["lack_of_fit"] = lof
    fl: dict[str, Any] = {}
    if floor and p < 0 and np.isfinite(s_last) and y_end > 0:
        last = diag[:, 0]
        l_lo = _bootstrap_quantiles(last, level)[0] if np.isfinite(last).any() else np.nan
        sd = float(np.std(diag[:, 2], ddof=1))
        bound = np.asarray(f.bound, dtype=float)
        b_end = float(bound[np.argmax(np.asarray(f.x))]) if bound.size == len(f.x) else np.nan
        flagged = bool(
            n_last >= FLOOR_MIN_POINTS
            and l_lo > FLOOR_RATE_FRACTION * p
            and y_end > FLOOR_NOISE_SE * sd
        )
        fl = dict(
            last_decade_slope=s_last,
            last_decade_ci_low=float(l_lo),
            value_at_max=y_end,
            bootstrap_sd_at_max=sd,
            in_bound_units=y_end / b_end if np.isfinite(b_end) and b_end > 0 else None,
            n_points=int(n_last),
            flagged=flagged,
            level=level,
        )
        f.extra["floor"] = fl
    by_ci = decide(ci, p, f.extra.get("half_width_limit"))
    if fl.get("flagged"):  # step 1
        size = fl["in_bound_units"]
        f.verdict = "inconsistent"
        f.reason = (
            f"floor: over the last decade ({n_last} points) the slope {s_last:.3g} "
            f"(CI low {fl['last_decade_ci_low']:.3g}) stays above {FLOOR_RATE_FRACTION * p:g} "
            f"while the value {y_end:.3g} at the largest "
            f"{f.knob} is {y_end / sd if sd > 0 else float('inf'):.3g} s.d. above 0"
            + (f"; the floor is {size:.3g} x the bound with constant 1" if size is not None else "")
        )
    elif by_ci[0] == "inconsistent":  # step 2, before the lack of fit
        f.verdict, f.reason = by_ci
        if lof.get("flagged"):
            f.reason += f" (whatever the lack of fit: slope change {change:.3g})"
    elif lof.get("flagged"):  # step 3
        f.verdict = "inconclusive"
        f.reason = (
            f"lack of fit: upper-half slope minus lower-half slope = {change:.3g} "
            f"[{lof['ci'][0]:.3g}, {lof['ci'][1]:.3g}]: not one power law over the range"
        )
    else:  # step 4
        f.verdict, f.reason = by_ci
    if level > CONFIDENCE:
        f.extra["multiplicity"] = dict(level=level, ci=list(ci))


def _bootstrap_quantiles(theta: np.ndarray, level: float) -> tuple[float, float]:
    t = theta[~np.isnan(theta)]
    if t.size < theta.size:
        return (float("nan"), float("nan"))
    return _quantiles(t, level)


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
    floor: bool | None = None,
    level: float = CONFIDENCE,
    half_width: float | None = None,
    _prefix: np.ndarray | None = None,
    _fast: bool = False,
) -> Fit:
    """The general fit: ``statistic(Y_resampled) -> (x_used, y_used)`` (positive values),
    slope of ``log y`` on ``log x`` with a seed bootstrap, decided by the verdict rule
    (module docstring; ``floor`` default: a decay claim in ``|D|``; ``level``: the level of
    the rule's CIs, 95% unless a multiplicity allowance asks for more). ``Y`` is
    ``(n_seeds, ...)``."""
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
    base["extra"]["half_width_limit"] = (
        half_width_limit(claimed) if half_width is None else half_width
    )
    if np.isnan(mean).all():  # Y is not (seeds, x): show the statistic's own values
        shown = np.full(x.size, np.nan)
        for xv, yv in zip(xs, ys, strict=True):
            shown[np.argmin(np.abs(x - xv))] = yv
        base["mean"] = shown.tolist()
    if xs.size < 3:
        nan2 = (float("nan"), float("nan"))
        return Fit(slope=float("nan"), ci=nan2, **base, **_few(xs, x, claimed, ys))
    slope = _slope(xs, ys)
    x_max = float(x.max())
    floor = (knob == "|D|" and claimed < 0) if floor is None else floor

    def stat(idx: np.ndarray) -> np.ndarray:
        xb, yb = statistic(Y[idx.astype(np.int64)])
        if xb.size < 2:
            return np.array([-np.inf if claimed < 0 else np.nan, np.nan, np.nan, 0.0])
        return np.array([_slope(xb, yb), *_diagnostics(xb, yb, x_max, claimed)])

    fast = _fast_positive_means(x, Y, x_max) if _fast else None
    draws = bootstrap_draws(n, stat, _resamples(level), _prefix, fast)
    theta = draws[:, 0]
    ci, note = _ci_and_note(theta[:N_RESAMPLES])
    base["extra"]["n_points_fitted"] = int(xs.size)
    f = Fit(slope=slope, ci=ci, verdict="inconclusive", reason="", **base)
    if note:
        f.extra["bootstrap"] = note
    if "undefined" in (note or ""):
        f.reason = note
        return f
    n_last = int((xs >= x_max / 10.0).sum())
    _apply_rule(f, theta, draws[:, 1:], _diagnostics(xs, ys, x_max, claimed), level, floor, n_last)
    f._refit = functools.partial(
        fit_statistic, x, Y, statistic, claimed, name=name, knob=knob, bound=bound,
        extra=extra, floor=floor, half_width=half_width, _prefix=draws, _fast=_fast,
    )  # fmt: skip
    return f


def _ols(lx: np.ndarray, ly: np.ndarray) -> np.ndarray:
    """Row-wise OLS slopes of ``ly (R, k)`` on ``lx (k,)``."""
    dx = lx - lx.mean()
    return (ly - ly.mean(axis=1, keepdims=True)) @ dx / np.dot(dx, dx)


def _fast_positive_means(x: np.ndarray, Y: np.ndarray, x_max: float):
    """The bootstrap rows of :func:`fit_exponent`'s statistic for every resample whose seed
    means are all positive, at once (``ok``); the other rows are left to the loop."""
    order = np.argsort(x)
    xs = x[order]
    lx = np.log(xs)
    last = xs >= x_max / 10.0
    lo, hi = _halves(xs)

    def fast(idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m = Y[idx].mean(axis=1)[:, order]  # (R, n_x)
        thr = ZERO_RTOL * np.maximum(np.abs(m).max(axis=1, keepdims=True), 1e-300)
        ok = (m > thr).all(axis=1)
        rows = np.full((len(idx), 4), np.nan)
        if ok.any():
            ly = np.log(np.where(ok[:, None], m, 1.0))
            rows[:, 0] = _ols(lx, ly)
            rows[:, 1] = _ols(lx[last], ly[:, last]) if last.sum() >= 2 else np.nan
            rows[:, 2] = (
                _ols(lx[hi], ly[:, hi]) - _ols(lx[lo], ly[:, lo]) if xs.size >= 4 else np.nan
            )
            rows[:, 3] = m[:, -1]
        return rows, ok

    return fast


def with_multiplicity(fits: Sequence[Fit], family_size: int | None = None) -> list[Fit]:
    """The multiplicity allowance of a headline that is the worst of ``m`` fits (module
    docstring): each fit ``inconsistent`` at 95% is redecided with the rule's CIs at level
    ``1 - 0.05 / m``; the others are returned as they are. ``m`` is ``family_size`` when
    given (the number of fits *tested* for the headline, where only some of them enter it,
    e.g. fixed-instance fits that enter only when inconsistent), else ``len(fits)``."""
    m = len(fits) if family_size is None else int(family_size)
    if m < len(fits):
        raise ValueError(f"family_size = {m} < the {len(fits)} fits given")
    out = []
    for f in fits:
        refit = getattr(f, "_refit", None)
        if m > 1 and f.verdict == "inconsistent" and refit is not None:
            g = refit(level=1.0 - (1.0 - CONFIDENCE) / m)
            g.ci = f.ci  # the reported CI stays the 95% one; the adjusted one is in extra
            g.extra["multiplicity"]["family_size"] = m
            g.extra["multiplicity"]["verdict_at_95"] = f.verdict
            if g.verdict != "inconsistent":  # the allowance only withholds an inconsistent
                g.verdict = "inconclusive"
                g.reason = (
                    f"inconsistent at 95% ({f.reason}) but not at the Bonferroni level "
                    f"{g.extra['multiplicity']['level']:.4g} of a headline of {m} fits"
                )
            out.append(g)
        else:
            out.append(f)
    return out


def bootstrap_draws(
    n: int,
    stat: Callable[[np.ndarray], Any],
    n_resamples: int,
    prefix: np.ndarray | None = None,
    fast: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]] | None = None,
) -> np.ndarray:
    """``stat(seed indices)`` on ``n_resamples`` resamples of the ``n`` seeds (one
    ``integers(0, n, (n_resamples, n))`` draw of ``default_rng(BOOT_SEED)``: the first 999
    rows are :func:`bootstrap_ci`'s), as a float array of one row per resample; ``prefix``:
    the rows already computed for the first resamples of the same draw (reused)."""
    rng = np.random.default_rng(BOOT_SEED)
    idx = rng.integers(0, n, size=(n_resamples, n), dtype=np.int64)
    k = 0 if prefix is None else min(len(prefix), n_resamples)
    todo = idx[k:]
    if fast is not None and len(todo):
        # the same numbers for the resamples ``fast`` can do at once (``rows[ok]``); the
        # others one by one
        rows, ok = fast(todo)
        for j in np.flatnonzero(~ok):
            rows[j] = np.atleast_1d(stat(todo[j]))
        rest = rows
    else:
        rest = np.array([np.atleast_1d(stat(i)) for i in todo], dtype=np.float64)
    head = [] if k == 0 else [prefix[:k]]
    return np.concatenate(head + ([rest] if len(rest) else []))


def _ci_and_note(theta: np.ndarray) -> tuple[tuple[float, float], str | None]:
    undefined = int(np.isnan(theta).sum())
    if undefined:
        return (float("nan"), float("nan")), (
            f"CI undefined: in {undefined} of {theta.size} bootstrap resamples fewer than 2 "
            "points are positive, so the slope is undefined there"
        )
    lo, hi = _quantiles(theta, CONFIDENCE)
    vanishing = int(np.isneginf(theta).sum())
    note = (
        f"in {vanishing} of {theta.size} bootstrap resamples fewer than 2 points stay "
        "positive: the quantity vanishes faster than any power there (slope -inf)"
        if vanishing
        else None
    )
    return (lo, hi), note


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
    theta = bootstrap_draws(n, stat, N_RESAMPLES)[:, 0]
    return _ci_and_note(theta)


def _few(xs: np.ndarray, x: np.ndarray, claimed: float, ys=()) -> dict[str, str]:
    """The verdict with fewer than 3 positive points (module docstring, rule step 0)."""
    if claimed < 0 and xs.size == 0:
        return {
            "verdict": "consistent",
            "reason": f"zero at every point: the quantity is 0 (to 1e-12) at all {x.size} "
            "knob values, so there is no exponent to fit and the bound holds there",
        }
    where = ", ".join(f"{xv:g}: {yv:.3g}" for xv, yv in zip(xs, ys, strict=False))
    if claimed < 0 and xs.max() < x.max():
        return {
            "verdict": "consistent",
            "reason": f"positive at {xs.size} of {x.size} points only ({where}); 0 (to 1e-12) "
            "at the rest, the largest included, so it vanishes faster than any power",
        }
    return {
        "verdict": "inconclusive",
        "reason": f"only {xs.size} of {x.size} points with a positive mean ({where})",
    }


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
        x, Y, _positive_means(x), claimed, name=name, knob=knob, bound=bound, extra=extra,
        _fast=np.asarray(Y).ndim == 2,
    )  # fmt: skip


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
    "paper_total": "paper regime, total error",
    "paper_estimation": "paper regime, estimation only",
    "corrected_total": "corrected regime, total error",
    "supplementary": "supplementary",
}


def fit_from_dict(d: dict[str, Any]) -> Fit:
    """A :class:`Fit` from its ``as_dict()`` record in an evidence JSON (extra keys such
    as ``role`` and ``width`` are dropped)."""
    names = {f for f in Fit.__dataclass_fields__}
    kw = {k: v for k, v in d.items() if k in names}
    kw["ci"] = tuple(float(v) for v in kw["ci"])
    return Fit(**kw)


#: A log-log panel's x axis reaches this factor beyond the smallest and the largest knob.
X_MARGIN = 1.25


def _spread(xs: np.ndarray, gap: float) -> np.ndarray:
    """The sorted positive ``xs``, thinned so that neighbours are at least ``gap`` apart in
    log10 (the first and the last always kept): tick positions whose labels cannot run
    into each other however unevenly the knob values are spaced."""
    lx = np.log10(xs)
    keep = [0]
    for i in range(1, lx.size):
        if lx[i] - lx[keep[-1]] >= gap - 1e-12:
            keep.append(i)
    if keep[-1] != lx.size - 1:  # the last value replaces a neighbour too close to it
        keep[-1] = lx.size - 1
    if len(keep) > 1 and lx[keep[-1]] - lx[keep[-2]] < gap - 1e-12:
        del keep[-2]
    return xs[keep]


def _log_ticks(ax: Any, x: np.ndarray) -> None:
    """Log x axis whose labels never overlap: some of the knob values themselves, at least a
    sixth of the axis apart (:func:`_spread`), when the range is under two decades, else
    decades only (no minor labels)."""
    from matplotlib.ticker import FixedLocator, FuncFormatter, LogLocator, NullFormatter

    ax.set_xscale("log")
    xs = np.unique(x[np.isfinite(x) & (x > 0)])
    ax.xaxis.set_minor_formatter(NullFormatter())
    if xs.size and xs.max() / xs.min() < 100:
        span = np.log10(xs.max() / xs.min()) + 2 * np.log10(X_MARGIN)
        ax.xaxis.set_major_locator(FixedLocator(_spread(xs, span / 6)))
        ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:.3g}"))
    else:
        ax.xaxis.set_major_locator(LogLocator(base=10, numticks=6))


def _anchor(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """The geometric centre of the points (where the fitted and claimed lines cross)."""
    return float(np.exp(np.mean(np.log(x)))), float(np.exp(np.mean(np.log(y))))


def _through(x: np.ndarray, centre: tuple[float, float], slope: float) -> np.ndarray:
    return centre[1] * (x / centre[0]) ** slope


def _points(f: Fit) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(x, mean, sem, ok)`` of ``f``, cut to a common length; ``ok``: the points a log-log
    panel can show (finite, positive knob and mean)."""
    x = np.asarray(f.x, dtype=float)
    y = np.asarray(f.mean, dtype=float)
    n = min(x.size, y.size)
    x, y = x[:n], y[:n]
    s = np.asarray(f.sem, dtype=float)[:n] if len(f.sem) >= n else np.full(n, np.nan)
    return x, y, s, np.isfinite(x) & (x > 0) & np.isfinite(y) & (y > 0)


def has_points(f: Fit) -> bool:
    """Whether ``f`` has a point a log-log panel can show (figures leave the others out)."""
    return bool(_points(f)[3].any())


def fit_note(f: Fit) -> str:
    """``name (reason)`` of a fit a figure leaves out (its text says so instead)."""
    return f"{f.name} ({f.reason})"


def panel_title(f: Fit, role: str | None = None, width: int = 52) -> str:
    """A panel's title: ``[role] name``, then verdict, slope, CI and claimed exponent, each
    part wrapped at ``width`` characters."""
    head = (f"[{_ROLE_NAMES.get(role, role)}] " if role else "") + f.name
    lo, hi = f.ci
    tail = f"{f.verdict}: slope {f.slope:.3g}, CI [{lo:.3g}, {hi:.3g}], claimed {f.claimed:g}"
    return textwrap.fill(head, width) + "\n" + textwrap.fill(tail, width)


def draw_fit(ax: Any, f: Fit, *, role: str | None = None, width: int = 52) -> set[str]:
    """One log-log panel of ``f`` on ``ax``: seed means with standard-error bars, the fitted
    line with its 95% CI of slopes as a band, a line of the *claimed* slope through the same
    centre, and the bound with constant 1 where known. The y range is set by the data and
    the lines, so error bars that reach below it are clipped at the axis (a bar reaching
    zero would otherwise stretch a log axis down to 1e-18). The axes' gid is ``fit:<name>``
    (what a test reads back). Returns the names of the drawn elements (for one shared
    legend). A fit with no point to show is an error: figures leave it out
    (:func:`has_points`) and name it in their text."""
    drawn: set[str] = set()
    x, y, s, ok = _points(f)
    n = x.size
    if not ok.any():
        raise ValueError(f"{f.name}: no point to plot ({f.reason}); leave the panel out")
    ax.set_gid(f"fit:{f.name}")
    lo, hi = f.ci
    ax.set_title(
        panel_title(f, role, width), fontsize=FONT, color=VERDICT_COLOURS.get(f.verdict, "black")
    )
    ax.tick_params(labelsize=FONT)
    ax.set_xlabel(f.knob, fontsize=FONT)
    quantity = str(f.extra.get("quantity", "quantity"))
    if "N(eps)" in f.name:  # sample-complexity fits: y is the |D| needed for accuracy eps
        quantity = f"N(eps): |D| needed for {quantity} <= eps"
    ax.set_ylabel(textwrap.fill(quantity, 40), fontsize=FONT)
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
    # points a fit left out (not converged, outside a gate: ``extra["left_out"]``) are drawn
    # hollow and grey: measured, but not what the fit rests on
    out = np.isin(xo, np.asarray(f.extra.get("left_out") or [], float))
    for sel, style in ((~out, dict(color="C0")), (out, dict(color="0.55", mfc="none"))):
        if sel.any():
            e = err[sel]
            ax.errorbar(xo[sel], yo[sel], yerr=e if e.any() else None, fmt="o", ms=4,
                        capsize=2.5, zorder=4, gid="measured", **style)  # fmt: skip
            drawn.add("measured" if style["color"] == "C0" else "left_out")
    if "N(eps)" in f.name:
        drawn.add("neps")
    ax.set_yscale("log")
    ax.set_ylim(ylo, yhi)
    _log_ticks(ax, xo)
    ax.set_xlim(xo.min() / X_MARGIN, xo.max() * X_MARGIN)
    return drawn


def _legend_handles(drawn: set[str]) -> tuple[list[Any], list[str]]:
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    spec = [
        ("measured", Line2D([], [], color="C0", marker="o", ls="", ms=5), "seed mean"),
        (
            "left_out",
            Line2D([], [], color="0.55", marker="o", mfc="none", ls="", ms=5),
            "seed mean left out of the fit (not converged or outside the gate)",
        ),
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


def left_out_text(fits: Sequence[Fit]) -> str:
    """The line a figure carries for the fits it has no panel for (none: empty)."""
    if not fits:
        return ""
    return "no point to plot, so no panel: " + "; ".join(fit_note(f) for f in fits)


def plot_fits(
    path: Path,
    fits: Sequence[Fit],
    title: str,
    *,
    roles: Sequence[str] | None = None,
    cols: int = 4,
) -> Path:
    """Log-log panels (:func:`draw_fit`), ``cols`` per row, one legend for all of them
    below, the title above; every text at :data:`FONT` points. Fits with no point to show
    get no panel (the grid shrinks); the title names them with their reason. Written
    atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    roles = [None] * len(fits) if roles is None else list(roles)
    shown = [(f, r) for f, r in zip(fits, roles, strict=True) if has_points(f)]
    empty = [f for f in fits if not has_points(f)]
    n = len(shown)
    cols = max(1, min(cols, n))
    rows = int(np.ceil(n / cols))
    fig = plt.figure(figsize=(5.0 * cols, 4.3 * rows + 1.2), layout="constrained")
    drawn: set[str] = set()
    if n:
        axes = np.atleast_1d(fig.subplots(rows, cols, squeeze=False)).ravel()
        for ax, (f, role) in zip(axes, shown, strict=False):
            drawn |= draw_fit(ax, f, role=role)
        for ax in axes[n:]:
            ax.axis("off")
    note = left_out_text(empty)
    fig.suptitle(
        textwrap.fill(title, 45 * cols) + ("\n" + textwrap.fill(note, 45 * cols) if note else ""),
        fontsize=FONT + 2,
    )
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


# ------------------------------------------------- shared by the sweeps' measures
def _eps_grid(curves: np.ndarray) -> np.ndarray | None:
    """curves (..., N) seed-mean errors; the common reachable eps range (module doc)."""
    c = curves.reshape(-1, curves.shape[-1])
    run_max = np.maximum.accumulate(c[:, ::-1], axis=1)[:, ::-1]
    hi = float(run_max[:, 0].min()) / 1.5
    lo = 1.5 * float(np.max([max(r[-1], 1e-12 * r[0]) for r in c]))
    return None if lo >= hi else np.geomspace(hi, lo, 6)


def fit_n_eps(
    N: np.ndarray,
    Y: np.ndarray,
    curve: Callable[[np.ndarray], np.ndarray],
    *,
    name: str,
    extra: dict[str, Any],
    claimed: float = 2.0,
) -> Fit:
    """theorem_3's exponent of ``N(eps)`` against ``1/eps`` (``claimed``, the paper's 2):
    ``curve(Yb)`` maps ``Y`` (seeds first) or a bootstrap resample of its seeds to the error
    curve on the increasing grid ``N``; ``N(eps)`` (``n_for_eps``) on the eps grid of ``_eps_grid``
    (points censored at ``N[0]`` or never reached dropped); ``inconclusive`` with "empty eps
    range" where that grid is empty. ``extra`` gets the grid as ``eps``."""
    eps = _eps_grid(curve(Y)[None])
    if eps is None:
        return Fit(name, "1/eps", claimed, float("nan"), (float("nan"),) * 2, "inconclusive",
                   "empty eps range", [], [], [], extra=extra)  # fmt: skip
    x = 1.0 / eps

    def stat(Yb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m = curve(Yb)
        Ns = np.array([n_for_eps(N, m, e) for e in eps])
        ok = np.isfinite(Ns) & (Ns > N[0])
        return x[ok], Ns[ok]

    return fit_statistic(x, Y, stat, claimed, name=name, knob="1/eps",
                         half_width=sample_complexity_half_width("1/eps"),
                         extra={**extra, "eps": eps.tolist()})  # fmt: skip


def _out(rel: str):
    """Where this run writes ``rates/<rel>`` (``proofs_check.outputs``)."""
    return output_path(f"rates/{rel}")


def _name(rel: str) -> str:
    """The name the evidence gives a rate file: its place in the tracked layout,
    ``proofs_check/results/rates/<rel>``, wherever this run wrote it (``written``), so that
    the evidence JSON has the same bytes in every results directory."""
    return rel_path(RESULTS_DIR / rel)
