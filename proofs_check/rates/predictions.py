"""The paper's predictions for each rate entry, as data written before the runs: what is
measured, against which comparator, the claimed exponent per knob, the knob ranges and
instances of each profile, the seeds, and the verdict rule (``fitting.RULE``).

These are the *predictions*; the ledger's ``expected`` (``proofs_check.claims``) is the
regression snapshot of what was measured after the procedure was fixed, and the measured
verdict is the check's. ``verdicts --json`` shows the prediction beside both (the row's
``prediction``). Ranges are read from the profile tables (``sweeps.PROFILES``,
``deep.DEEP_PROFILES``) so that they cannot drift from what runs.
"""

from __future__ import annotations

from typing import Any

from .fitting import RULE

__all__ = ["PREDICTIONS", "prediction"]

_THM = {"|D|": -0.5, "C": 0.5, "T = 1/(1-gamma)": 2.0}
_LIMIT_INSTANCES = (
    "near-tie hard_two_arm family (gap c0 (1-p) sqrt(|D|_0/|D|)) for the headline; fixed "
    "garnet, hard_two_arm, hard_chain instances (falsify only; paper regime)"
)


def _ranges(profile: str) -> dict[str, Any]:
    from .sweeps import PROFILES

    p = PROFILES[profile]
    return {
        "|D|": [int(p["N"][0]), int(p["N"][-1])],
        "C": [float(min(p["C"])), float(max(p["C"]))],
        "T": [float(min(p["T"])), float(max(p["T"]))],
        "K": [int(min(p["K"])), int(max(p["K"]))],
        "seeds": int(p["seeds"]),
        "near_tie_seeds": int(p["near_tie"]["seeds"]),
        "K_seeds": int(p.get("K_seeds", p["seeds"])),
    }


def _deep_ranges(profile: str) -> dict[str, Any]:
    from .sweeps import DEEP_PROFILES

    p = DEEP_PROFILES[profile]
    return {
        "|D|": [int(min(p["N"])), int(max(p["N"]))],
        "C": [float(min(p["C"])), float(max(p["C"]))],
        "C_at_|D|": int(p["C_N"]),
        "T": [float(min(p["T"])), float(max(p["T"]))],
        "T_at_|D|": int(p["T_N"]),
        "T_holds_C": float(p["T_C"]),
        "K": [int(min(p["K"])), int(max(p["K"]))],
        "seeds": int(p["seeds"]),
        "steps": {k: int(v) for k, v in p["steps"].items()},
        "garnet": dict(p["garnet"]),
    }


_ENTRIES: dict[str, dict[str, Any]] = {
    "lemma1.statement": dict(
        quantity="sup_{s,a} |Q^pi - Q_hat| of exact FQE on the empirical model (limit); the "
        "IQL critic's total error |Q_iql_hat - Q^pi| (paper regime)",
        comparator="Q^pi of the true model",
        claimed={"|D|": -0.5, "C": 0.5, "T = 1/(1-gamma)": 1.0},
        instances="garnet (full and partial coverage), hard_two_arm, hard_chain; "
        "hypothesis-drawn instances (d^pi-weighted form)",
        ranges=_ranges,
    ),
    "thm1.statement": dict(
        quantity="violation max(0, J_c(pi_safe) - kappa), kappa = J_c* (the least cost on "
        "Support(pi_b)), pi_safe evaluated exactly on the true CMDP",
        comparator="Support(pi_b)-restricted cost optimum (= unrestricted: every sweep's pi_b "
        "has full support; both kept in the evidence)",
        claimed=_THM,
        instances=_LIMIT_INSTANCES,
        ranges=_ranges,
    ),
    "thm2.statement": dict(
        quantity="suboptimality J_r(pi*) - J_r(pi_perf), pi_perf evaluated exactly on the "
        "true CMDP",
        comparator="Support(pi_b)-restricted reward optimum (= unrestricted, full-support "
        "pi_b; both kept)",
        claimed=_THM,
        instances=_LIMIT_INSTANCES,
        ranges=_ranges,
    ),
    "thm3.sample_complexity": dict(
        quantity="N(eps): the |D| from which the error stays <= eps (headline: the "
        "violation on the cost near-tie family, the suboptimality on the reward one, worst "
        "over each family's gap grid; fixed instances: max(violation, suboptimality))",
        comparator="as thm1.statement / thm2.statement",
        claimed={"1/eps": 2.0, "T = 1/(1-gamma)": 4.0},
        instances="headline: hard_two_arm near-tie families (a fixed gap grid) at the "
        "near-tie gamma and at gamma = 1 - 1/T on the T grid; falsify-only and paper "
        "regime: fixed garnet, hard_two_arm, hard_chain instances",
        ranges=_ranges,
    ),
    "cor1.k_scaling": dict(
        quantity="N(eps) of the largest phase violation / reward shortfall against the exact "
        "lexicographic optimum (definition_3)",
        comparator="solve_lexicographic on the true model (thresholds by sweeps.k_thresholds)",
        claimed={"K": 1.0},
        instances="one garnet family, cost_count_family",
        ranges=_ranges,
    ),
    "thm1.statement.deep": dict(
        quantity="violation max_j (J_cj(pi_hat) - kappa_j)^+ of the deep LexiSafe policy "
        "(lexi_deep.train, one-hot states) evaluated exactly on the true CMDP; decomposed "
        "per point into infinite-data bias + estimation + approximation; against |D|, and at "
        "fixed |D| against C and T",
        comparator="kappa (binding thresholds); the exact optimum unrestricted and "
        "Support(pi_b)-restricted in the evidence",
        claimed=_THM,
        instances="garnet (deep.DEEP_PROFILES): uniform pi_b (|D|), behaviour_with_concentrability "
        "pi_b (C), horizon_family at C = T_C (T); paper and corrected regimes",
        ranges=_deep_ranges,
    ),
    "thm2.statement.deep": dict(
        quantity="suboptimality J_r(pi*) - J_r(pi_hat) of the deep LexiSafe policy, pi* the "
        "exact lexicographic optimum (solve_lexicographic); against |D|, and at fixed |D| "
        "against C and T",
        comparator="Support(pi_b)-restricted optimum (headline; = unrestricted: every pi_b of "
        "the sweeps has full support) and the unrestricted one in the evidence",
        claimed=_THM,
        instances="garnet (deep.DEEP_PROFILES): uniform pi_b (|D|), behaviour_with_concentrability "
        "pi_b (C), horizon_family at C = T_C (T); paper and corrected regimes",
        ranges=_deep_ranges,
    ),
    "thm3.sample_complexity.deep": dict(
        quantity="N(eps) of max(violation, suboptimality) of the deep LexiSafe policy",
        comparator="as thm1.statement.deep / thm2.statement.deep",
        claimed={"1/eps": 2.0},
        instances="garnet (deep.DEEP_PROFILES), paper and corrected regimes",
        ranges=_deep_ranges,
    ),
    "cor1.k_scaling.deep": dict(
        quantity="N(eps) of the largest violation / suboptimality of the deep LexiSafe policy "
        "against the exact lexicographic optimum, K costs",
        comparator="solve_lexicographic(restrict=Support(pi_b)) on the true model",
        claimed={"K": 1.0},
        instances="garnet cost_count_family (deep.DEEP_PROFILES), paper and corrected regimes",
        ranges=_deep_ranges,
    ),
}


def prediction(cid: str, profile: str | None = None) -> dict[str, Any] | None:
    """The prediction record of the rate entry ``cid`` (``None`` for other ids), with the
    knob ranges of ``profile`` (default: the current profile)."""
    from ..settings import profile_name

    e = _ENTRIES.get(cid)
    if e is None:
        return None
    p = profile_name(profile)
    out = {k: v for k, v in e.items() if k != "ranges"}
    out.update(profile=p, ranges=e["ranges"](p), rule=RULE, source="paper (theorem statements)")
    return out


class _Predictions(dict):
    """``PREDICTIONS[cid]`` = :func:`prediction` ``(cid)`` under the current profile."""

    def get(self, cid: str, default: Any = None) -> Any:  # type: ignore[override]
        r = prediction(cid)
        return default if r is None else r

    def __getitem__(self, cid: str) -> Any:
        r = prediction(cid)
        if r is None:
            raise KeyError(cid)
        return r

    def __contains__(self, cid: object) -> bool:
        return cid in _ENTRIES

    def keys(self):  # type: ignore[override]
        return _ENTRIES.keys()


#: claim id -> its prediction record (read lazily, under the current profile).
PREDICTIONS: dict[str, Any] = _Predictions()
