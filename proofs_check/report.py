"""``lexisafe report --out DIR``: the ledger as a report a reader can open.

:func:`write_report` measures the claims (``checks.registry.measurements``, serially or on a
dask cluster) with the run's files going to ``DIR/results`` (``proofs_check.outputs``; the
tracked ``proofs_check/results/`` as well only with ``write_results=True``) and writes:

* ``DIR/README.md``: the verdict table (claim, what the paper asserts, the measured and the
  recorded verdict, the figure in one line, the headline PNG), then one section per claim:
  statement, location, kind, regime, the figure in full, the evidence (a link into DIR),
  the condition under which a refuted step holds, the headline PNG, the components of a
  rate claim as a table and as a second figure, and the counterexample as a table;
* ``DIR/figures/<claim id>.png``: one headline figure per claim that has numbers to draw:
  a rate claim's headline components (exponent summary and log-log panels with the claimed
  slope), a counterexample's ``lhs`` against ``rhs`` next to the relative gap of every
  example the search tried, or a per-case value against the limit of the verdict rule;
* ``DIR/counterexamples/``: copies of the stored counterexample files the rows cite, and
  ``DIR/results/``: this run's rate evidence (JSON, the component grids, run tables);
* ``DIR/verdicts.json``: the rows of ``lexisafe verdicts --json`` plus ``png`` (the headline
  figure, relative to DIR) and ``components_png`` (the grid, where there is one).

Every link in the README is relative to DIR, so the directory can be moved or archived.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import subprocess
import textwrap
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from .outputs import (
    COMMITTED,
    REPO_ROOT,
    RESULTS_ENV,
    WRITE_RESULTS_ENV,
    evidence_paths,
    rel_path,
)
from .rates.fitting import (
    FONT,
    VERDICT_COLOURS,
    Fit,
    draw_fit,
    left_out_text,
    save_figure,
    shared_legend,
)
from .rates.headline import carries, components_of, figure_fits, role_for
from .search import TOL

__all__ = ["write_report", "headline_figure", "figure_fits", "carries", "MAX_INLINE"]

#: Arrays with at most this many entries are shown in a counterexample's table.
MAX_INLINE = 12


# ----------------------------------------------------------------------------- environment
@contextlib.contextmanager
def _environ(values: Mapping[str, str | None]) -> Iterator[None]:
    """Set (``None``: unset) environment variables for the block, then restore them."""
    saved = {k: os.environ.get(k) for k in values}
    try:
        for k, v in values.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plt_ticker():
    import matplotlib.ticker

    return matplotlib.ticker


def _wrap(text: str, width: int) -> str:
    return textwrap.fill(text, width, break_long_words=False, break_on_hyphens=False)


# ----------------------------------------------------------------------------- rate figures
def _which(row: dict[str, Any]) -> str:
    if row["id"].endswith(".paper_regime"):
        return "paper-regime total error"
    if row["id"].endswith(".deep"):
        return "deep, paper-regime total error"
    return "headline"


def _short(name: str) -> str:
    return name.replace(" worst over c0", "").replace(
        "max(T1_paper_est,T2_paper_est)", "max(T1,T2)"
    )


def draw_exponents(ax: Any, fits: Sequence[Fit]) -> None:
    """Each component's fitted exponent minus the claimed one, with its 95% CI, against 0
    (the claimed exponent): the verdict rule at a glance (a CI entirely right of 0 is
    ``inconsistent``; entirely left, or narrower than the width limit, ``consistent``)."""
    ys = np.arange(len(fits))[::-1]
    finite = [v - f.claimed for f in fits for v in (f.slope, *f.ci) if np.isfinite(v)]
    span = max([abs(v) for v in finite] + [0.5]) * 1.15
    lo_lim, hi_lim = -span, span
    for y, f in zip(ys, fits, strict=True):
        col = VERDICT_COLOURS.get(f.verdict, "black")
        lo, hi = (v - f.claimed for v in f.ci)
        if np.isfinite(lo) or np.isfinite(hi):
            a = lo if np.isfinite(lo) else lo_lim
            b = hi if np.isfinite(hi) else hi_lim
            ax.plot([a, b], [y, y], "-", color=col, lw=3, solid_capstyle="butt")
            if not np.isfinite(lo):
                ax.annotate(
                    "", (lo_lim, y), (lo_lim * 0.85, y), arrowprops=dict(arrowstyle="->", color=col)
                )
        if np.isfinite(f.slope):
            ax.plot([f.slope - f.claimed], [y], "o", color=col, ms=6)
        note = f.verdict if np.isfinite(f.slope) else f"{f.verdict} (no fit)"
        ax.text(
            1.01, y, note, transform=ax.get_yaxis_transform(), va="center", fontsize=FONT, color=col
        )
    ax.axvline(0.0, color="C2", ls="--", lw=1.6)
    ax.set_xlim(lo_lim, hi_lim)
    ax.set_ylim(-0.7, len(fits) - 0.3)
    ax.set_yticks(ys)
    ax.set_yticklabels(
        [
            _wrap(_short(f.name) + ("" if "claimed" in f.name else f" (claimed {f.claimed:g})"), 75)
            for f in fits
        ]
    )
    ax.tick_params(labelsize=FONT)
    ax.set_xlabel(
        "fitted exponent minus claimed exponent: point = fit, bar = 95% bootstrap CI; "
        "dashed = claimed",
        fontsize=FONT,
    )
    ax.grid(axis="x", alpha=0.3)


def _without_exponent(parts: dict[str, list[Fit]]) -> str:
    drawn = [f for f in parts["panels"] if not np.isfinite(f.slope)]
    if not drawn:
        return ""
    return "points but no exponent (panel only): " + "; ".join(
        f"{_short(f.name)} ({f.reason})" for f in drawn
    )


def rate_figure(path: Path, row: dict[str, Any], evidence: dict[str, Any]) -> Path | None:
    """The headline figure of a rate row (:func:`figure_fits`): the exponent summary of its
    components with an exponent on top, the log-log panels of those with points below
    (``fitting.draw_fit``: seed means with clipped error bars, the fit with its CI band, the
    claimed slope, the bound with constant 1); the grid has as many panels as there are
    components to draw, and the title names the components left out. ``None`` when no
    component has anything to draw."""
    parts = figure_fits(row, evidence)
    summary, panels = parts["summary"], parts["panels"]
    if not summary and not panels:
        return None
    plt = _plt()
    n_all = len(summary) + len(parts["left_out"]) + sum(not np.isfinite(f.slope) for f in panels)
    cols = max(1, min(3, len(panels)))
    rows = int(math.ceil(len(panels) / cols))
    notes = [t for t in (left_out_text(parts["left_out"]), _without_exponent(parts)) if t]
    title = _wrap(
        f"{row['id']}: measured {row['verdict']} (recorded {row['expected']}); "
        f"the {n_all} {_which(row)} component{'s' if n_all != 1 else ''}",
        140,
    )
    title += "".join("\n" + _wrap(t, 140) for t in notes)
    n_title = title.count("\n") + 1
    top_h = (0.55 * len(summary) + 1.6 if summary else 0.0) + 0.25 * n_title
    bottom_h = 4.4 * rows + 1.0 if panels else 0.0
    fig = plt.figure(figsize=(15.0, top_h + bottom_h), layout="constrained")
    if summary and panels:
        top, bottom = fig.subfigures(2, 1, height_ratios=[top_h, bottom_h], hspace=0.04)
    else:
        top = bottom = fig
    if summary:
        ax = top.subplots()
        ax.set_gid("exponents")
        draw_exponents(ax, summary)
    top.suptitle(title, fontsize=FONT + 2)
    if panels:
        axes = np.atleast_1d(bottom.subplots(rows, cols, squeeze=False)).ravel()
        drawn: set[str] = set()
        for ax, f in zip(axes, panels, strict=False):
            drawn |= draw_fit(ax, f)
        for ax in axes[len(panels) :]:
            ax.axis("off")
        shared_legend(bottom, drawn)
    return save_figure(fig, path)


# ----------------------------------------------------------------------------- exact figures
def _draw_lhs_rhs(
    ax: Any, lhs: float, rhs: float, what: str, stored: bool, sides: Sequence[str] | None = None
) -> None:
    vals = [lhs, rhs]
    names = (
        ["lhs", "rhs"]
        if not sides
        else [_wrap(f"{k}:\n{v}", 24) for k, v in zip(["lhs", "rhs"], sides, strict=True)]
    )
    pos = all(v > 0 for v in vals)
    log = pos and max(vals) / min(vals) > 30
    cols = [VERDICT_COLOURS["refuted"] if lhs > rhs else VERDICT_COLOURS["holds"], "#57606a"]
    ax.barh([1, 0], vals, color=cols, height=0.6)
    if log:
        ax.set_xscale("log")
        ax.set_xlim(min(vals) / 5, max(vals) * 20)
    else:
        lo = min(0.0, *vals)
        hi = max(0.0, *vals)
        pad = 0.25 * (hi - lo or 1.0)
        ax.set_xlim(lo - (pad if lo < 0 else 0), hi + pad)
        # plain tick labels (no "1e-6" multiplier text at the axis end), at most 5 of them
        ax.xaxis.set_major_locator(plt_ticker().MaxNLocator(5))
        ax.xaxis.set_major_formatter(plt_ticker().FuncFormatter(lambda v, _: f"{v:.3g}"))
    for y, v in zip([1, 0], vals, strict=True):
        ax.text(v, y, f"  {v:.4g}", va="center", ha="left", fontsize=FONT)
    ax.set_yticks([1, 0])
    ax.set_yticklabels(names)
    ax.set_ylim(-0.7, 1.7)
    ax.tick_params(labelsize=FONT)
    src = "the stored counterexample, re-checked" if stored else "the minimal counterexample found"
    rel = ">" if lhs > rhs else "<="
    ax.set_title(_wrap(f"claimed: {what}; {src} has lhs {rel} rhs", 55), fontsize=FONT)
    ax.set_xlabel("value (lhs and rhs of the claimed inequality)", fontsize=FONT)


def _draw_gaps(ax: Any, gaps: Sequence[float]) -> None:
    g = np.asarray(gaps, dtype=float)
    g = g[np.isfinite(g)]
    k = np.arange(1, g.size + 1)
    bad = g > TOL
    ax.plot(k[~bad], g[~bad], "o", ms=3, color="#57606a", label="no violation")
    if bad.any():
        ax.plot(k[bad], g[bad], "o", ms=4, color=VERDICT_COLOURS["refuted"], label="violation")
    ax.axhline(TOL, color=VERDICT_COLOURS["refuted"], ls="--", lw=1.2)
    ax.axhspan(TOL, 1.0, color=VERDICT_COLOURS["refuted"], alpha=0.07)
    ax.set_yscale("symlog", linthresh=1e-12, linscale=1.0)
    ax.set_ylim(-1.0, 1.0)
    ax.set_yticks([-1, -1e-3, -1e-6, -1e-9, 0, 1e-9, 1e-6, 1e-3, 1])
    ax.yaxis.set_minor_locator(plt_ticker().NullLocator())
    ax.tick_params(labelsize=FONT)
    ax.set_xlabel("example, in the order tried (generation, then shrinking)", fontsize=FONT)
    ax.set_ylabel("(lhs - rhs) / (1 + |lhs| + |rhs|)", fontsize=FONT)
    worst = float(g.max()) if g.size else float("nan")
    ax.set_title(
        _wrap(
            f"every example the search tried (n = {g.size}): worst relative gap {worst:.3g}; "
            f"dashed = violation threshold {TOL:g}",
            55,
        ),
        fontsize=FONT,
    )


def _symlog_ticks(ax: Any, lin: float, values: np.ndarray) -> None:
    """Major x ticks of a symlog axis that never overlap: 0 and at most 4 powers of ten on
    each side that holds data (every k-th decade), no minor ticks."""
    ticks = [0.0]
    for sign in (-1.0, 1.0):
        side = np.abs(values[np.sign(values) == sign])
        if not side.size:
            continue
        lo, hi = math.floor(math.log10(lin)) + 1, math.ceil(math.log10(side.max()))
        step = max(1, math.ceil((hi - lo + 1) / 4))
        ticks += [sign * 10.0**e for e in range(hi, lo - 1, -step)]
    ax.set_xticks(sorted(ticks))
    ax.xaxis.set_minor_locator(plt_ticker().NullLocator())


def _draw_cases(ax: Any, cases: Sequence[dict[str, Any]], value_name: str) -> None:
    ys = np.arange(len(cases))[::-1]
    vals = np.array([c["value"] for c in cases], dtype=float)
    lims = np.array([c["limit"] for c in cases], dtype=float)
    ok = np.array([c["ok"] for c in cases], dtype=bool)
    pos = np.concatenate([np.abs(vals[vals != 0]), np.abs(lims[lims != 0])])
    lin = float(pos.min()) / 10 if pos.size else 1e-12
    ax.set_xscale("symlog", linthresh=lin, linscale=1.0)
    _symlog_ticks(ax, lin, np.concatenate([vals, lims]))
    ax.plot(lims, ys, "|", color="black", ms=14, mew=2)
    ax.plot(vals[ok], ys[ok], "o", color=VERDICT_COLOURS["holds"], ms=6)
    ax.plot(vals[~ok], ys[~ok], "o", color=VERDICT_COLOURS["refuted"], ms=6)
    ax.set_yticks(ys)
    ax.set_yticklabels([c["label"] for c in cases])
    ax.set_ylim(-0.7, len(cases) - 0.3)
    ax.tick_params(labelsize=FONT)
    ax.set_xlabel(_wrap(f"{value_name} (symlog scale)", 80), fontsize=FONT)
    ax.grid(axis="x", alpha=0.3)
    from matplotlib.lines import Line2D

    ax.legend(
        [
            Line2D([], [], color=VERDICT_COLOURS["holds"], marker="o", ls=""),
            Line2D([], [], color=VERDICT_COLOURS["refuted"], marker="o", ls=""),
            Line2D([], [], color="black", marker="|", ls="", ms=12, mew=2),
        ],
        ["case passes the rule", "case fails the rule", "limit of the verdict rule"],
        fontsize=FONT,
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
        frameon=False,
    )


def exact_figure(path: Path, row: dict[str, Any], details: dict[str, Any]) -> Path | None:
    """The headline figure of a non-rate row, from its measurement's ``details``: the
    counterexample's ``lhs`` against ``rhs`` and / or the relative gap of every example the
    search tried, or each case's value against the limit of the verdict rule; ``None`` when
    the check recorded nothing to draw."""
    has_pair = details.get("lhs") is not None and details.get("rhs") is not None
    gaps = details.get("gaps") or []
    cases = details.get("cases") or []
    plt = _plt()
    title = _wrap(f"{row['id']}: measured {row['verdict']} (recorded {row['expected']})", 110)
    if cases:
        fig = plt.figure(figsize=(14, 0.42 * len(cases) + 2.2), layout="constrained")
        _draw_cases(fig.subplots(), cases, details.get("value_name", "value"))
    elif has_pair or gaps:
        n = int(has_pair) + int(bool(gaps))
        fig = plt.figure(figsize=(6.5 * n, 4.6), layout="constrained")
        fig.get_layout_engine().set(w_pad=0.15, wspace=0.08)
        axes = np.atleast_1d(fig.subplots(1, n)).ravel()
        i = 0
        if has_pair:
            what = details.get("inequality", "lhs <= rhs")
            _draw_lhs_rhs(
                axes[0],
                float(details["lhs"]),
                float(details["rhs"]),
                what,
                bool(details.get("stored")),
                details.get("sides"),
            )
            i = 1
        if gaps:
            _draw_gaps(axes[i], gaps)
    else:
        return None
    fig.suptitle(title, fontsize=FONT + 2)
    return save_figure(fig, path)


def headline_figure(
    path: Path, row: dict[str, Any], details: dict[str, Any], evidence: dict[str, Any] | None
) -> Path | None:
    """The claim's headline PNG at ``path`` (module docstring), or ``None``."""
    if row["kind"] == "asymptotic rate":
        if evidence is None and details.get("fit") is not None:
            evidence = {"components": [details["fit"]]}  # a one-fit rate check (checks.eq23)
        if evidence is not None:
            return rate_figure(path, row, evidence)
    return exact_figure(path, row, details)


# ----------------------------------------------------------------------------- evidence
def _copy_into(src: Path, dst: Path) -> Path:
    dst.parent.mkdir(parents=True, exist_ok=True)
    if src.resolve() != dst.resolve():
        shutil.copyfile(src, dst)
    return dst


def _local_results(out: Path, written: dict[str, str]) -> dict[str, Path]:
    """This run's rate files inside ``out/results`` (copied there when the run wrote them
    elsewhere: ``write_results``, or a measurement cached earlier in the process)."""
    from .outputs import TRACKED_RESULTS

    local = {}
    for key, p in written.items():
        src = Path(p).resolve()
        for root in (out / "results", TRACKED_RESULTS):
            with contextlib.suppress(ValueError):
                rel = src.relative_to(root.resolve())
                break
        else:
            rel = Path("rates") / src.parent.name / src.name
        local[key] = _copy_into(src, out / "results" / rel)
    return local


def _evidence_file(out: Path, evidence: str) -> Path | None:
    """The file ``evidence`` (one file a row names) as a path inside ``out`` (copied there:
    a stored counterexample to ``out/counterexamples/``, committed rate evidence to
    ``out/committed/results/``), or ``None`` when the evidence is not a file (a description
    of the search)."""
    if not evidence.endswith(".json"):
        return None
    src = Path(evidence)
    src = src if src.is_absolute() else REPO_ROOT / src
    if not src.exists():
        return None
    with contextlib.suppress(ValueError):
        src.resolve().relative_to(out)
        return src.resolve()
    from .outputs import PACKAGE

    try:
        rel = src.resolve().relative_to(PACKAGE)
    except ValueError:
        return _copy_into(src, out / "counterexamples" / src.name)
    if rel.parts[0] != "counterexamples":  # committed rate evidence: DIR/committed/results/...
        rel = Path("committed") / rel
    return _copy_into(src, out / rel)


# ----------------------------------------------------------------------------- markdown
def _cell(text: str) -> str:
    return " ".join(str(text).split()).replace("|", "\\|")


def _one_line(text: str, n: int = 150) -> str:
    t = " ".join(text.split())
    return t if len(t) <= n else t[: n - 1].rstrip() + "…"


def _anchor(cid: str) -> str:
    """GitHub's anchor of a heading ``cid``: lower case, punctuation except ``-``/``_``
    dropped, spaces to ``-``."""
    return "".join(ch for ch in cid.lower() if ch.isalnum() or ch in "-_ ").replace(" ", "-")


def _link(out: Path, p: Path) -> str:
    return os.path.relpath(p, out).replace(os.sep, "/")


def _fmt_num(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _fmt_array(a: Any) -> str:
    arr = np.asarray(a, dtype=float)
    if arr.size > MAX_INLINE:
        return f"array of shape {arr.shape} (in the JSON file)"
    return json.dumps(
        np.vectorize(lambda v: float(f"{v:.4g}"))(arr).tolist() if arr.size else arr.tolist()
    )


def counterexample_table(path: Path) -> list[str]:
    """A stored counterexample as markdown table lines: the model's sizes, each small
    array and number, the recorded ``lhs`` / ``rhs`` and metadata."""
    data = json.loads(path.read_text())
    ex = data.get("example", {})
    lines = ["| field | value |", "|---|---|"]
    m = ex.get("m")
    if isinstance(m, dict) and "P" in m:
        P = np.asarray(m["P"], dtype=float)
        S, A = P.shape[0], P.shape[1]
        K = len(m.get("c") or [])
        lines.append(
            f"| model | S = {S}, A = {A}, K = {K}, gamma = {_fmt_num(float(m['gamma']))} |"
        )
        for key in ("P", "r", "c", "d0"):
            if key in m and np.asarray(m[key]).size:
                lines.append(f"| `{key}` | {_cell(_fmt_array(m[key]))} |")
    for key, v in sorted(ex.items()):
        if key == "m":
            continue
        if isinstance(v, dict) and "__array__" in v:
            lines.append(f"| `{key}` | {_cell(_fmt_array(v['__array__']))} |")
        elif isinstance(v, (int, float, str)):
            lines.append(f"| `{key}` | {_cell(_fmt_num(v))} |")
        elif isinstance(v, list):
            lines.append(f"| `{key}` | {_cell(_fmt_array(v))} |")
    for key, v in sorted(data.items()):
        if key in ("example", "claim"):
            continue
        if isinstance(v, (int, float)) or (isinstance(v, str) and len(v) < 120):
            val = _fmt_num(float(v)) if key in ("lhs", "rhs") else _fmt_num(v)
            lines.append(f"| {key} | {_cell(val)} |")
        elif (
            isinstance(v, list)
            and len(v) <= MAX_INLINE
            and all(isinstance(x, (int, float)) for x in v)
        ):
            lines.append(f"| {key} | {_cell(_fmt_array(v))} |")
    return lines


def _components_table(comps: Sequence[dict[str, Any]]) -> list[str]:
    lines = [
        "| component | role | knob | slope | 95% CI | claimed | verdict | why |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for c in comps:
        lo, hi = c["ci"]
        lines.append(
            f"| {_cell(c['name'])} | {c.get('role', '-')} | {_cell(c['knob'])} | "
            f"{c['slope']:.3g} | [{lo:.3g}, {hi:.3g}] | {c['claimed']:g} | {c['verdict']} | "
            f"{_cell(c['reason'])} |"
        )
    return lines


def _git_commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            cwd=REPO_ROOT,
            capture_output=True,
            text=True,
            timeout=10,
        )
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=REPO_ROOT,
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    if out.returncode != 0:
        return "unknown"
    return out.stdout.strip() + (" (with uncommitted changes)" if dirty.stdout.strip() else "")


def _markdown(out: Path, entries: list[dict[str, Any]], header: dict[str, str]) -> str:
    rows = [e["row"] for e in entries]
    same = sum(r["verdict"] == r["expected"] for r in rows)
    lines = [
        "# LexiSafe: the paper's claims, measured",
        "",
        f"{len(rows)} claims; {same} measured verdicts equal the recorded ones"
        + ("." if same == len(rows) else f", **{len(rows) - same} differ**."),
        "",
        f"- command: `{header['command']}`",
        f"- profile: `{header['profile']}`; code: {header['commit']}",
        "- this run's files: [`results/`](results/) (rate evidence JSON, component grids, run "
        "tables); stored counterexamples cited by the rows: "
        "[`counterexamples/`](counterexamples/); headline figures: [`figures/`](figures/); "
        "the rows as JSON: [`verdicts.json`](verdicts.json)",
        "",
        "Verdicts: `holds` / `refuted` (exact claims: adversarial search, a counterexample "
        "re-checked exactly), `consistent` / `inconsistent` / `inconclusive` (rate claims: a "
        "fitted exponent's 95% CI against the claimed exponent).",
        "",
        "| claim | the paper asserts | measured | recorded | figure (one line) | PNG |",
        "|---|---|---|---|---|---|",
    ]
    for e in entries:
        r = e["row"]
        mark = r["verdict"] if r["verdict"] == r["expected"] else f"**{r['verdict']}**"
        png = f"[png]({e['png']})" if e["png"] else "—"
        lines.append(
            f"| [{r['id']}](#{_anchor(r['id'])}) | {_cell(r['statement'])} | {mark} | "
            f"{r['expected']} | {_cell(_one_line(r['figure']))} | {png} |"
        )
    lines.append("")
    for e in entries:
        r, claim = e["row"], e["claim"]
        ok = r["verdict"] == r["expected"]
        lines += [
            f"## {r['id']}",
            "",
            f"**Measured: {r['verdict']}** (recorded: {r['expected']}"
            + (")" if ok else "; **differs**)"),
            "",
            f"- **Statement** (what the paper asserts): {r['statement']}",
            f"- **Location**: `{r['label']}`, {r['location']}",
            f"- **Kind**: {r['kind']}",
            f"- **Regime**: {r['regime']}",
            f"- **Figure**: {r['figure']}",
        ]
        if e["evidence_file"] is not None:
            link = _link(out, e["evidence_file"])
            line = f"- **Evidence**: [`{link}`]({link})"
            if e["committed_file"] is not None:
                c = _link(out, e["committed_file"])
                line += f" (this run's file); committed: [`{c}`]({c}) (`{e['committed']}`)"
            lines.append(line)
        else:
            lines.append(f"- **Evidence**: {r['evidence']}")
        if r.get("condition"):
            lines.append(f"- **Condition**: {r['condition']}")
        if claim is not None and claim.plan:
            lines.append(f"- **Plan**: {claim.plan}")
        lines.append("")
        if e["png"]:
            lines += [f"![{r['id']}]({e['png']})", ""]
        if e["components"]:
            lines += [
                f"Components of the {_which(r)} verdict:",
                "",
                *_components_table(e["components"]),
                "",
            ]
        if e["components_png"]:
            lines += [
                f"Every component of this claim's measurement (headline, paper regime, "
                f"supplementary): [`{e['components_png']}`]({e['components_png']})",
                "",
            ]
        if e["counterexample"]:
            lines += ["Counterexample:", "", *e["counterexample"], ""]
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------- entry point
def write_report(
    out_dir: str | Path,
    claims: Sequence[str] | None = None,
    progress: bool = True,
    scheduler: str | None = None,
    n_workers: int | None = None,
    write_results: bool = False,
) -> list[dict]:
    """Measure ``claims`` (default: all) and write the report into ``out_dir`` (module
    docstring); returns the verdict rows, each with ``png`` and ``components_png`` added
    (paths relative to ``out_dir``, or ``None``). Progress (claims, then figures) goes to
    stderr. ``write_results``: also rewrite the tracked ``proofs_check/results/``."""
    from .checks.registry import measurements
    from .claims import claim as claim_record
    from .settings import profile_name

    out = Path(out_dir).resolve()
    (out / "figures").mkdir(parents=True, exist_ok=True)
    env = {RESULTS_ENV: str(out / "results"), WRITE_RESULTS_ENV: "1" if write_results else None}
    with _environ(env):
        pairs = measurements(claims, progress=progress, scheduler=scheduler, n_workers=n_workers)
    entries = []
    bar = tqdm(pairs, desc="figures", disable=not progress)
    for row, m in bar:
        bar.set_postfix_str(row["id"], refresh=False)
        details = dict(m.details)
        evidence = None
        local: dict[str, Path] = {}
        if "written" in details:
            local = _local_results(out, details["written"])
            evidence = json.loads(local["evidence"].read_text())
        fig = headline_figure(out / "figures" / f"{row['id']}.png", row, details, evidence)
        written, committed = evidence_paths(row["evidence"])
        ev_file = local.get("evidence") or _evidence_file(out, written)
        committed_file = None if committed is None else _evidence_file(out, committed)
        if committed_file is not None and committed_file == ev_file:
            committed_file = None
        if ev_file is not None and committed is not None:  # the row names files inside DIR
            row = dict(row, evidence=f"{_link(out, ev_file)}{COMMITTED}{committed})")
        cx = None
        if ev_file is not None and "written" not in details and row["verdict"] == "refuted":
            cx = counterexample_table(ev_file)
        comps = components_of(evidence, role_for(row)) if evidence is not None else []
        try:
            claim = claim_record(row["id"])
        except KeyError:
            claim = None
        entries.append(
            dict(
                row=row,
                claim=claim,
                png=None if fig is None else _link(out, fig),
                components_png=_link(out, local["plot"]) if "plot" in local else None,
                evidence_file=ev_file,
                committed_file=committed_file,
                committed=committed,
                components=comps,
                counterexample=cx,
            )
        )
    bar.close()
    header = dict(
        command="lexisafe report --out "
        + rel_path(out)
        + "".join(f" --claim {c}" for c in claims or [])
        + (" --write-results" if write_results else ""),
        profile=profile_name(),
        commit=_git_commit(),
    )
    (out / "README.md").write_text(_markdown(out, entries, header))
    result = [dict(e["row"], png=e["png"], components_png=e["components_png"]) for e in entries]
    (out / "verdicts.json").write_text(json.dumps(result, indent=1) + "\n")
    return result
