"""``lexisafe report``: one README with the verdict table and a section per claim, links that
resolve inside the report directory, and figures a reader can read (every text at least
10 pt, no two texts overlapping, error bars clipped to the axis, the claimed slope drawn)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from proofs_check import report
from proofs_check.rates.fitting import FONT, Fit, plot_fits

#: Cheap claims of every figure type: a refuted search (counterexample), a holding search,
#: a rate control (log-log panels), per-case values (exact LPs).
CHEAP = ["lemma1.eq20", "thm1.pdl", "control.rate_wrong_exponent", "def1.cmdp_as_lexicographic"]


# ----------------------------------------------------------------------------- helpers
def drawn_texts(fig) -> list[tuple[object, object]]:
    """``(text, box)`` of every non-empty text drawn when ``fig`` is rendered (tick labels
    outside the view exist as objects but are not drawn, so they are not listed)."""
    from matplotlib.text import Text

    seen = []
    real = Text.draw

    def record(self, renderer):
        real(self, renderer)
        if self.get_visible() and self.get_text().strip():
            seen.append((self, self.get_window_extent(renderer)))

    Text.draw = record
    try:
        fig.canvas.draw()
    finally:
        Text.draw = real
    return seen


def small_texts(fig) -> list[str]:
    """Drawn texts of ``fig`` smaller than :data:`FONT` points."""
    return [
        f"{t.get_text()!r} at {t.get_fontsize():g} pt"
        for t, _ in drawn_texts(fig)
        if t.get_fontsize() < FONT - 1e-9
    ]


def overlapping_texts(fig) -> list[tuple[str, str]]:
    """Pairs of drawn texts of ``fig`` whose boxes intersect (boxes shrunk by 2% / 10% so
    that texts that merely touch do not count)."""
    boxes = [
        (t.get_text(), bb.shrunk(0.98, 0.9))
        for t, bb in drawn_texts(fig)
        if bb.width > 0 and bb.height > 0
    ]
    return [
        (a, b)
        for i, (a, ba) in enumerate(boxes)
        for b, bb in boxes[i + 1 :]
        if ba.overlaps(bb) and a != b
    ]


def broken_links(out: Path, markdown: str) -> list[str]:
    """Relative links and images of ``markdown`` that name no file under ``out``."""
    bad = []
    for target in re.findall(r"\]\(([^)#\s]+)\)", markdown):
        if "://" in target:
            continue
        p = (out / target).resolve()
        if not p.exists() or out.resolve() not in [p, *p.parents]:
            bad.append(target)
    return bad


@pytest.fixture
def figures(monkeypatch):
    """Every matplotlib figure the report saves, kept open for inspection."""
    import matplotlib.pyplot as plt

    kept = []
    real = report.save_figure

    def keep(fig, path, dpi=100):
        fig.canvas.draw()
        kept.append((Path(path).name, fig))
        buf = Path(path)
        buf.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(buf, format="png", dpi=dpi)
        return buf

    monkeypatch.setattr(report, "save_figure", keep)
    yield kept
    for _, fig in kept:
        plt.close(fig)
    assert real is not None


@pytest.fixture
def written(tmp_path, figures):
    out = tmp_path / "report"
    rows = report.write_report(out, claims=CHEAP, progress=False)
    return out, rows, figures


# ----------------------------------------------------------------------------- the report
def test_report_has_the_table_a_section_per_claim_and_self_contained_links(written):
    out, rows, _ = written
    md = (out / "README.md").read_text()
    assert [r["id"] for r in rows] == [c for c in report_order(CHEAP)]
    header = "| claim | the paper asserts | measured | recorded | figure (one line) | PNG |"
    assert header in md
    for r in rows:
        assert f"## {r['id']}" in md
        assert f"[{r['id']}](#{report._anchor(r['id'])})" in md
        assert {"id", "verdict", "expected", "figure", "evidence", "png"} <= set(r)
        assert r["png"] and (out / r["png"]).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert broken_links(out, md) == []
    # the stored counterexample is copied in and shown as a table
    assert (out / "counterexamples" / "lemma1.eq20.json").exists()
    assert "| `Q_hat` |" in md and "| model | S = 1, A = 2" in md
    # the rate control's evidence and grid are this run's files inside the report
    rate = next(r for r in rows if r["id"] == "control.rate_wrong_exponent")
    assert rate["components_png"].startswith("results/rates/")
    assert json.loads((out / "verdicts.json").read_text()) == rows


def report_order(ids):
    from proofs_check.claims import CLAIMS

    return [c.id for c in CLAIMS if c.id in ids]


def test_negative_control_broken_links_are_found(tmp_path):
    (tmp_path / "a.png").write_bytes(b"x")
    md = "![ok](a.png) [bad](figures/missing.png) [out](../../etc/passwd) [web](https://x.y)"
    assert broken_links(tmp_path, md) == ["figures/missing.png", "../../etc/passwd"]


def test_report_figures_are_legible(written):
    _, _, figs = written
    assert len(figs) == len(CHEAP)
    for name, fig in figs:
        assert small_texts(fig) == [], name
        assert overlapping_texts(fig) == [], name


def test_negative_control_small_and_overlapping_texts_are_found():
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    ax.set_title("a title", fontsize=6)
    ax.text(0.5, 0.5, "one", transform=ax.transAxes, fontsize=12)
    ax.text(0.5, 0.5, "two", transform=ax.transAxes, fontsize=12)
    assert small_texts(fig) == ["'a title' at 6 pt"]
    assert ("one", "two") in overlapping_texts(fig)
    plt.close(fig)


# ----------------------------------------------------------------------------- the panels
def _fit(sem_scale: float) -> Fit:
    x = np.geomspace(100, 1e5, 6)
    mean = 3.0 * x**-0.5
    return Fit(
        name="synthetic error vs |D| with a long name that has to wrap over two lines",
        knob="|D|",
        claimed=-0.5,
        slope=-0.5,
        ci=(-0.6, -0.4),
        verdict="consistent",
        reason="test",
        x=x.tolist(),
        mean=mean.tolist(),
        sem=(sem_scale * mean).tolist(),
        bound=(30 * x**-0.5).tolist(),
        extra={"quantity": "error"},
    )


def test_error_bars_are_clipped_to_the_axis_and_the_claimed_slope_is_drawn(tmp_path):
    """Standard errors larger than the means (bars reaching zero) must not stretch the log
    axis: the lower limit stays within a factor 2 of the smallest mean or line; the panel
    has a line of exactly the claimed slope; with two many-panel grids the text stays at
    10 pt and nothing overlaps."""
    import matplotlib.pyplot as plt

    f = _fit(sem_scale=1 - 1e-12)  # bars reaching down to 1e-12 of the mean
    fig, ax = plt.subplots()
    from proofs_check.rates.fitting import draw_fit

    drawn = draw_fit(ax, f)
    assert "clipped" in drawn
    lo = ax.get_ylim()[0]
    assert lo >= min(f.mean) / 2.0 * 0.999
    claimed = [ln for ln in ax.get_lines() if ln.get_gid() == "claimed"]
    assert len(claimed) == 1
    xd, yd = (np.asarray(v, dtype=float) for v in claimed[0].get_data())
    slope = np.polyfit(np.log(xd), np.log(yd), 1)[0]
    assert slope == pytest.approx(f.claimed)
    plt.close(fig)
    # negative control: without the clipping, matplotlib's autoscale goes far below
    fig, ax = plt.subplots()
    ax.errorbar(f.x, f.mean, yerr=f.sem, fmt="o")
    ax.set_yscale("log")
    assert ax.get_ylim()[0] < min(f.mean) / 100
    plt.close(fig)


def test_component_grid_is_legible(tmp_path, monkeypatch):
    import matplotlib.pyplot as plt

    from proofs_check.rates import fitting

    kept = []
    monkeypatch.setattr(fitting, "save_figure", lambda fig, path, dpi=100: kept.append(fig))
    fits = [_fit(0.3) for _ in range(7)] + [
        Fit(
            "empty",
            "C",
            0.5,
            float("nan"),
            (float("nan"),) * 2,
            "inconclusive",
            "no |D| with a positive mean",
            [1, 2],
            [],
            [],
        )
    ]
    plot_fits(tmp_path / "g.png", fits, "a grid of eight components " * 3)
    (fig,) = kept
    assert small_texts(fig) == []
    assert overlapping_texts(fig) == []
    plt.close(fig)


# ----------------------------------------------------------------------------- the command
def test_report_command_progress_on_stderr_result_on_stdout(tmp_path):
    out = tmp_path / "r"
    p = subprocess.run(
        [sys.executable, "-m", "proofs_check", "report", "--out", str(out), "--claim", "thm1.pdl"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout == f"report: {out / 'README.md'}\n"
    assert "claims" in p.stderr and "figures" in p.stderr  # the two progress bars
    assert "Warning" not in p.stderr, p.stderr[-2000:]
    assert (out / "figures" / "thm1.pdl.png").exists()


# ----------------------------------------------------------------------------- every claim
def outside_texts(fig) -> list[str]:
    """Drawn texts of ``fig`` that reach outside the figure (a title cut at the edge)."""
    W, H = fig.canvas.get_width_height()
    return [
        t.get_text()
        for t, bb in drawn_texts(fig)
        if bb.x0 < -1 or bb.y0 < -1 or bb.x1 > W + 1 or bb.y1 > H + 1
    ]


def test_negative_control_a_text_cut_at_the_edge_is_found():
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(3, 2))
    ax.set_title("a title much too long for a figure three inches wide " * 2, fontsize=10)
    assert outside_texts(fig)
    plt.close(fig)


def _committed(cid: str) -> Path | None:
    from proofs_check.outputs import TRACKED_RESULTS

    stem = {"thm1.network_factor": "network_size"}.get(cid, cid.replace(".", "_"))
    p = TRACKED_RESULTS / "rates" / "ci" / f"{stem}.json"
    return p if p.exists() else None


def _committed_result(cid: str, profile=None) -> dict:
    """A rate measurement as ``rates.measured`` returns it, read from the committed evidence
    (no sweep, no training)."""
    p = _committed(cid)
    res = json.loads(p.read_text())
    res["written"] = {"evidence": str(p), "plot": str(p.with_suffix(".png")), "csv": ""}
    return res


@pytest.fixture(scope="module")
def every_row():
    """``(row, details, evidence)`` of every claim of the ledger: the rate claims with
    committed evidence (``.deep`` included) built from it by their checks, every other claim
    measured (``registry.measure``, cached for the process, so the suite measures it once)."""
    from proofs_check import rates
    from proofs_check.checks import rate_claims, registry
    from proofs_check.claims import CLAIMS
    from proofs_check.rates import network

    mp = pytest.MonkeyPatch()
    mp.setattr(rates, "measured", _committed_result)
    mp.setattr(network, "measured_network_factor", lambda: _committed_result("thm1.network_factor"))
    out = []
    try:
        for c in CLAIMS:
            base = c.id.removesuffix(".paper_regime")
            if _committed(base) is not None:
                m = registry.CHECKS[c.id]()
            else:
                m = registry.measure(c.id)
            evidence = None
            if "written" in m.details:
                evidence = json.loads(Path(m.details["written"]["evidence"]).read_text())
            row = dict(id=c.id, kind=c.kind, verdict=m.verdict, expected=c.expected)
            out.append((dict(row, figure=m.figure), dict(m.details), evidence))
    finally:
        mp.undo()
    assert rate_claims is not None
    return out


def test_every_claim_has_a_figure(every_row, tmp_path, figures):
    from proofs_check.claims import CLAIMS

    missing = [
        row["id"]
        for row, details, evidence in every_row
        if report.headline_figure(tmp_path / f"{row['id']}.png", row, details, evidence) is None
    ]
    assert [r["id"] for r, _, _ in every_row] == [c.id for c in CLAIMS]
    assert missing == [], f"{len(missing)} claims without a figure: {missing}"
    assert len(list(tmp_path.glob("*.png"))) == len(CLAIMS)


def _expected_panels(row: dict, evidence: dict) -> tuple[list[dict], list[dict]]:
    """From the evidence alone: the components a rate row's headline figure stands for
    (the paper regime's total error for ``.paper_regime`` rows, both regimes' and the
    tabular learners' for ``.deep`` rows, else the headline ones; all when the evidence has
    no roles), and those with a point to plot."""
    roles = {"headline"}
    if row["id"].endswith(".paper_regime"):
        roles = {"paper_total"}
    elif row["id"].endswith(".deep"):  # both regimes and the tabular learners, as its evidence
        roles = {"paper_total", "corrected_total", "supplementary"}
    comps = evidence["components"]
    if any("role" in c for c in comps):
        comps = [c for c in comps if c.get("role") in roles]

    def points(c):
        n = min(len(c["x"]), len(c["mean"]))
        x, y = np.asarray(c["x"][:n], float), np.asarray(c["mean"][:n], float)
        return bool((np.isfinite(x) & (x > 0) & np.isfinite(y) & (y > 0)).any())

    return comps, [c for c in comps if points(c)]


def _carried(text: str, c: dict) -> bool:
    value = f"{c['slope']:.3g}" if np.isfinite(c["slope"]) else "no exponent"
    i = text.find(c["name"])
    while i >= 0:
        if value in text[i + len(c["name"]) : i + len(c["name"]) + 120]:
            return True
        i = text.find(c["name"], i + 1)
    return False


def test_rate_figures_have_one_panel_per_fit_with_data_and_their_text_names_each_fit(
    every_row, tmp_path, figures
):
    """Each rate claim's headline PNG against its evidence: one log-log panel per component
    with a point to plot (the axes' gid names it) and nothing else, each with its points
    drawn; no panel that says "nothing to plot"; the exponent summary has a row per fitted
    exponent only; no text overlaps another or leaves the figure; the row's figure text
    carries every fit the PNG draws."""
    checked = 0
    for row, details, evidence in every_row:
        if row["kind"] != "asymptotic rate":
            continue
        if evidence is None:
            evidence = {"components": [details["fit"]]}
        comps, with_points = _expected_panels(row, evidence)
        before = len(figures)
        report.headline_figure(tmp_path / f"{row['id']}.png", row, details, evidence)
        assert len(figures) == before + 1, row["id"]
        fig = figures[-1][1]
        panels = [ax for ax in fig.axes if (ax.get_gid() or "").startswith("fit:")]
        assert [ax.get_gid()[4:] for ax in panels] == [c["name"] for c in with_points], row["id"]
        for ax in panels:
            pts = [ln for ln in ax.get_lines() if ln.get_gid() == "measured"]
            assert pts and len(pts[0].get_xdata()) > 0, (row["id"], ax.get_gid())
        texts = [t.get_text() for t, _ in drawn_texts(fig)]
        assert not [t for t in texts if "nothing to plot" in t], row["id"]
        fitted = [c for c in comps if np.isfinite(c["slope"])]
        summary = [ax for ax in fig.axes if ax.get_gid() == "exponents"]
        if fitted:
            (ax,) = summary
            assert len(ax.get_yticks()) == len(fitted), row["id"]
        assert overlapping_texts(fig) == [], row["id"]
        assert outside_texts(fig) == [], row["id"]
        drawn = {c["name"]: c for c in fitted + with_points}
        missing = [n for n, c in drawn.items() if not _carried(row["figure"], c)]
        assert missing == [], f"{row['id']}: the figure text leaves out {missing}"
        checked += 1
    assert checked == 19  # every asymptotic-rate claim of the ledger
