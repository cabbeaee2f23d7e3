"""Which check measures which claim of the ledger (``proofs_check.claims``), and the runner.

``CHECKS[claim id]`` is a function of no arguments returning a :class:`~.common.Measurement`;
:func:`measure` runs it once per process, :func:`verdicts` runs every claim of the ledger and
puts its record beside the measured verdict. Importing this module registers the gap function
of every searched claim (``common.GAPS``, which ``test_counterexamples.py`` re-checks exactly).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence

from ..claims import CLAIMS
from ..engine import map_tasks
from ..outputs import evidence_row
from . import alg, corrected, eq23, lexi, steps
from .common import Measurement, comparator_setting, inequality_check, lemma_setting
from .definitions import measure_cmdp_as_lexicographic
from .rate_claims import measure_network_factor, rate_check

__all__ = ["CHECKS", "SEARCHES", "measure", "measurements", "verdicts"]

Check = Callable[[], Measurement]


#: claim id -> ``(strategy, gap, keyword arguments)`` of every searched claim (the exact-step
#: checks), for ``proofs_check.mutants`` and the targeted searches of ``proofs_check.maximise``.
SEARCHES: dict[str, tuple] = {}


def _search(claim_id: str, strategy, gap: Callable, **kw) -> tuple[str, Check]:
    """``(claim_id, inequality_check(claim_id, strategy, gap, **kw))``, recorded in
    :data:`SEARCHES`."""
    SEARCHES[claim_id] = (strategy, gap, kw)
    return claim_id, inequality_check(claim_id, strategy, gap, **kw)


def _rates(claim_id: str) -> list[tuple[str, Check]]:
    """A rate claim's limit-regime check and its ``.paper_regime`` twin."""
    return [
        (claim_id, rate_check(claim_id)),
        (f"{claim_id}.paper_regime", rate_check(claim_id, "paper")),
    ]


_IDENTITY = "|lhs - rhs| <= 0"

CHECKS: dict[str, Check] = dict(
    [
        # ------------------------------------------------------------------ lemma_1
        _search("lemma1.contraction", lemma_setting(two_q=True), steps.gap_contraction),
        _search("lemma1.eq19", lemma_setting(), steps.gap_eq19),
        _search(
            "lemma1.eq20",
            lemma_setting(),
            steps.gap_eq20,
            what="||T Q_hat - Q_hat||_inf^2 <= C E_{d^{pi_b}}[(T Q_hat - Q_hat)^2] (eq_20 squared)",
            sides=("||T Q_hat - Q_hat||_inf^2", "C E_{d^{pi_b}}[(T Q_hat - Q_hat)^2]"),
        ),
        _search("lemma1.eq20_corrected", lemma_setting(), steps.gap_eq20_corrected),
        _search(
            "lemma1.uniform_convergence",
            lemma_setting(),
            steps.gap_uniform_convergence,
            what="lim gap <= 0",
        ),
        _search(
            "lemma1.uniform_convergence.frozen_target",
            lemma_setting(two_q=True),
            steps.gap_frozen_target,
            what=_IDENTITY,
        ),
        ("lemma1.eq23_rate", eq23.measure_rate),
        ("lemma1.eq23_scale", eq23.measure_scale),
        _search("lemma1.eq24", lemma_setting(), steps.gap_eq24, what="lim lhs <= 0"),
        *_rates("lemma1.statement"),
        # ------------------------------------------------------------------ theorem_1
        _search("thm1.pdl", comparator_setting(), steps.gap_pdl, what=_IDENTITY),
        _search("thm1.advantage_split", comparator_setting(), steps.gap_advantage_split),
        _search("thm1.advantage_split.iql_v", comparator_setting(), steps.gap_advantage_split_iql),
        _search(
            "thm1.advantage_split.greedy",
            comparator_setting(pi_safe="greedy"),
            steps.gap_advantage_split_signed,
        ),
        _search("thm1.eq29_first", comparator_setting(), steps.gap_eq29_first),
        _search("thm1.eq29", comparator_setting(), steps.gap_eq29),
        _search("thm1.sup_as_mean", comparator_setting(), steps.gap_sup_as_mean, what=_IDENTITY),
        _search("thm1.jensen", comparator_setting(), steps.gap_jensen),
        _search("thm1.jensen.iql_v", comparator_setting(), steps.gap_jensen_iql),
        _search("thm1.closeness", comparator_setting(), steps.gap_closeness),
        _search("thm1.closeness.iql_v", comparator_setting(), steps.gap_closeness_iql),
        _search("thm1.closeness.iql_v_bias", comparator_setting(), steps.gap_closeness_iql_bias),
        _search("thm1.factor2", comparator_setting(pi_safe="awr"), steps.gap_factor2),
        _search("thm1.factor2.greedy", comparator_setting(pi_safe="greedy"), steps.gap_factor2),
        _search("thm1.any_C_safe", steps.any_C_setting(), steps.gap_any_C),
        _search(
            "thm1.pi_safe_is_pi_beta",
            comparator_setting(pi_safe="behaviour"),
            steps.gap_pi_safe_is_pi_beta,
            what="lim J_c(pi_b) - kappa <= 0",
        ),
        *_rates("thm1.statement"),
        ("thm1.statement.deep", rate_check("thm1.statement.deep")),
        ("thm1.network_factor", measure_network_factor),
        # ------------------------------------------------------ theorem_2, theorem_3, corollary_1
        _search("thm2.factor2", comparator_setting(nu="r", pi_safe="awr"), steps.gap_factor2),
        _search(
            "thm2.factor2.greedy",
            comparator_setting(nu="r", pi_safe="greedy"),
            steps.gap_factor2,
        ),
        _search("thm2.any_C_perf", steps.any_C_setting(nu="r"), steps.gap_any_C),
        _search(
            "thm2.eq34",
            comparator_setting(nu="r"),
            steps.gap_eq34,
            what="lim ||Q* - Q_hat_r|| <= 0",
        ),
        *_rates("thm2.statement"),
        ("thm2.statement.deep", rate_check("thm2.statement.deep")),
        _search(
            "thm3.inversion",
            steps.rate_parameters(),
            steps.gap_theorem3_inversion,
            what="max bound = eps",
        ),
        *_rates("thm3.sample_complexity"),
        ("thm3.sample_complexity.deep", rate_check("thm3.sample_complexity.deep")),
        *_rates("cor1.k_scaling"),
        ("cor1.k_scaling.deep", rate_check("cor1.k_scaling.deep")),
        # ------------------------------------------------------ definitions, algorithms
        ("def1.cmdp_as_lexicographic", measure_cmdp_as_lexicographic),
        ("alg.loss_signs", alg.measure_loss_signs),
        ("alg.loss_signs.mc", lambda: alg.measure_loss_signs("alg.loss_signs.mc", alg.MC_KEYS)),
        _search(
            "alg.update_identical",
            alg.loss_setting(key="L_r_eq11"),
            alg.gap_update_identical,
            what=_IDENTITY,
        ),
        _search("alg.smoothing", alg.smoothing_setting(), alg.gap_smoothing),
        ("alg.constant_steps", lexi.measure_constant_steps),
        _search(
            "alg.no_underestimation",
            alg.underestimation_setting(),
            alg.gap_no_underestimation,
        ),
        _search(
            "alg.no_underestimation.behaviour",
            alg.underestimation_setting(),
            alg.gap_no_underestimation_behaviour,
        ),
        ("alg.lambda_update", alg.measure_lambda_update),
        (
            "alg.fixed_point",
            lambda: lexi.measure_fixed_point(
                "alg.fixed_point", "paper", ("dataset_value",), ("closed_form", "gradient")
            ),
        ),
        (
            "alg.fixed_point.limit",
            lambda: lexi.measure_fixed_point(
                "alg.fixed_point.limit", "limit", ("policy_exact",), ("closed_form",)
            ),
        ),
        ("alg.fixed_point.corrected", corrected.measure_fixed_point_corrected),
        ("alg.phase_order", lexi.measure_phase_order),
        ("alg.no_safety_drift", lambda: lexi.measure_no_safety_drift("alg.no_safety_drift")),
        (
            "alg.no_safety_drift.intended",
            lambda: lexi.measure_no_safety_drift("alg.no_safety_drift.intended", ("intended",)),
        ),
        # ------------------------------------------------------------------ negative controls
        _search(
            "control.contraction_gamma2",
            lemma_setting(two_q=True),
            steps.gap_contraction_gamma2,
        ),
        _search("control.eq19_without_horizon", lemma_setting(), steps.gap_eq19_without_horizon),
        _search(
            "control.pdl_missing_factor",
            comparator_setting(pi_star="arbitrary"),
            steps.gap_pdl_missing_factor,
            what=_IDENTITY,
        ),
        _search(
            "control.contraction_optimality",
            lemma_setting(two_q=True),
            steps.gap_optimality_contraction,
        ),
        _search(
            "control.pdl_any_pair",
            comparator_setting(pi_star="arbitrary"),
            steps.gap_pdl,
            what=_IDENTITY,
        ),
        ("control.rate_true_exponent", rate_check("control.rate_true_exponent")),
        ("control.rate_wrong_exponent", rate_check("control.rate_wrong_exponent")),
    ]
)

if set(CHECKS) != {c.id for c in CLAIMS}:  # pragma: no cover - a programming error
    raise RuntimeError(
        "proofs_check.checks.registry: claims without a check "
        f"{sorted({c.id for c in CLAIMS} - set(CHECKS))}, checks without a claim "
        f"{sorted(set(CHECKS) - {c.id for c in CLAIMS})}"
    )


@functools.cache
def measure(claim_id: str) -> Measurement:
    """The measured verdict of one claim (cached for the process)."""
    return CHECKS[claim_id]()


def _row_evidence(m: Measurement) -> str:
    """The row's ``evidence``: the file this run wrote with the committed one beside it
    (``outputs.evidence_row``), or the measurement's own text when it wrote no file."""
    written = (m.details.get("written") or {}).get("evidence") or m.details.get(
        "counterexample_written"
    )
    return m.evidence if written is None else evidence_row(written, m.evidence)


def measurements(
    ids: Sequence[str] | None = None,
    *,
    progress: bool = False,
    scheduler: str | None = None,
    n_workers: int | None = None,
) -> list[tuple[dict, Measurement]]:
    """``(row, measurement)`` for every claim of the ledger (or those named in ``ids``), in
    ledger order: the row as :func:`verdicts` gives it and the full :class:`Measurement`
    (its ``details`` hold what the report draws: search gaps, counterexample ``lhs`` /
    ``rhs``, per-case values, the paths of rate evidence written by this run)."""
    wanted = None if ids is None else set(ids)
    if wanted is not None and wanted - set(CHECKS):
        raise KeyError(f"unknown claim id(s): {sorted(wanted - set(CHECKS))}")
    chosen = [c for c in CLAIMS if wanted is None or c.id in wanted]
    measured = map_tasks(
        measure,
        [c.id for c in chosen],
        scheduler=scheduler,
        n_workers=n_workers,
        desc="claims",
        progress=progress,
    )
    out = []
    for c, m in zip(chosen, measured, strict=True):
        row = {
            "id": c.id,
            "label": c.label,
            "location": c.location,
            "kind": c.kind,
            "statement": c.statement,
            "regime": c.regime,
            "verdict": m.verdict,
            "expected": c.expected,
            "figure": m.figure,
            "evidence": _row_evidence(m),
            "condition": c.condition,
            # the paper's prediction (rate entries: proofs_check.rates.predictions), apart
            # from ``expected`` (the regression snapshot)
            "prediction": m.details.get("prediction"),
        }
        out.append((row, m))
    return out


def verdicts(
    ids: Sequence[str] | None = None,
    *,
    progress: bool = False,
    scheduler: str | None = None,
    n_workers: int | None = None,
) -> list[dict]:
    """Every claim of the ledger (or those named in ``ids``), in ledger order, with its
    measured and expected verdict, figure and evidence.

    Claims are measured one task each through :func:`proofs_check.engine.map_tasks`: in this
    process (``scheduler=None``: ``$LEXISAFE_SCHEDULER``, else serial) or on a dask cluster
    (``"local"`` or an address), with the same results; ``progress`` shows a bar over the
    claims (on stderr), labelled with the claim id. Files the checks write go to the results
    directory of ``proofs_check.outputs`` (not the tracked ``proofs_check/results/`` unless
    ``LEXISAFE_WRITE_RESULTS=1``).
    """
    rows = measurements(ids, progress=progress, scheduler=scheduler, n_workers=n_workers)
    return [row for row, _ in rows]
