"""The committed evidence of the rate claims (``proofs_check/results/rates/ci/*.json``) is
what the code measures now: each verdict row names the tracked file while a plain run
writes its own copy elsewhere (``proofs_check.outputs``), so the two must agree. Stale
evidence fails here; ``lexisafe verdicts --write-results`` refreshes it. Evidence from
trained networks records its platform (``lexi_deep.device.platform_fingerprint``) and is compared
bit for bit on that platform, by its verdicts on any other."""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path
from typing import Any

import pytest

from lexi_deep.device import platform_fingerprint
from proofs_check.outputs import TRACKED_RESULTS
from proofs_check.rates import MEASURES
from proofs_check.rates.network import measured_network_factor
from proofs_check.settings import profile_name

RTOL = 1e-9
VERDICT_KEYS = ("verdict", "paper_regime_verdict", "corrected_verdict")
#: Fields of the deep evidence that come from the exact tabular layer only.
TORCH_FREE_KEYS = ("optimum", "infinite_data", "kappa", "prediction", "rule")


def differences(a: Any, b: Any, where: str = "") -> list[str]:
    """Where two JSON values differ: numbers beyond ``RTOL`` (NaN equals NaN), any other
    value exactly."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = [f"{where}.{k}: only in one" for k in sorted(set(a) ^ set(b))]
        for k in sorted(set(a) & set(b)):
            out += differences(a[k], b[k], f"{where}.{k}")
        return out
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{where}: length {len(a)} != {len(b)}"]
        return [
            d
            for i, (x, y) in enumerate(zip(a, b, strict=True))
            for d in differences(x, y, f"{where}[{i}]")
        ]
    num = (int, float)
    if isinstance(a, num) and isinstance(b, num) and not isinstance(a, bool):
        if math.isnan(a) and math.isnan(b):
            return []
        return [] if math.isclose(a, b, rel_tol=RTOL, abs_tol=1e-300) else [f"{where}: {a} != {b}"]
    return [] if a == b else [f"{where}: {a!r} != {b!r}"]


def test_differences_sees_a_changed_number_and_a_changed_verdict():
    a = {"verdict": "consistent", "ci": [0.1, float("nan")], "n": 3}
    assert differences(a, json.loads(json.dumps(a))) == []
    assert differences(a, dict(a, verdict="inconsistent"))
    assert differences(a, dict(a, ci=[0.1 * (1 + 1e-6), float("nan")]))
    assert differences(a, dict(a, ci=[0.1]))


def _measured(cid: str) -> dict:
    if cid == "thm1.network_factor":
        return measured_network_factor()
    return MEASURES[cid]()


@pytest.mark.skipif(profile_name() != "ci", reason="only the ci profile's evidence is tracked")
@pytest.mark.parametrize("cid", [*MEASURES, "thm1.network_factor"])
def test_tracked_evidence_is_what_the_code_measures(cid):
    res = _measured(cid)
    tracked = TRACKED_RESULTS.parent.parent / res["evidence"]
    assert tracked.is_relative_to(TRACKED_RESULTS), res["evidence"]
    assert tracked.exists(), f"{tracked} is not tracked: lexisafe verdicts --write-results"
    fresh = json.loads(Path(res["written"]["evidence"]).read_text())
    old = json.loads(tracked.read_text())
    here = platform_fingerprint()
    if "platform" in old and old["platform"] != here:
        # trained networks: bit for bit only on the recording platform; elsewhere the
        # entry's verdicts, the regression gates' outcomes and the parts no network touches
        # (the exact optimum, the infinite-data answers, the thresholds) must be the recorded
        hw = ("cpu_capability", "machine", "cpu_model")
        if all(old["platform"].get(k) == here.get(k) for k in hw):
            warnings.warn(
                f"{res['evidence']}: recorded on this hardware with other versions "
                f"({old['platform']} vs {here}); compared by its verdicts only: refresh it "
                "with `lexisafe verdicts --write-results`",
                stacklevel=1,
            )
        keys = [k for k in VERDICT_KEYS if k in old]
        assert {k: fresh.get(k) for k in keys} == {k: old[k] for k in keys}, res["evidence"]
        gates = {k: g["passed"] for k, g in old.get("regression", {}).items()}
        assert {k: g["passed"] for k, g in fresh.get("regression", {}).items()} == gates
        for k in TORCH_FREE_KEYS:
            if k in old:
                diff = differences(old[k], fresh.get(k), f".{k}")
                assert not diff, f"{res['evidence']}: {diff[:3]}"
        return
    diff = differences(old, fresh)
    assert not diff, (
        f"{res['evidence']} is stale ({len(diff)} differences, e.g. {diff[:3]}); "
        "refresh it with `lexisafe verdicts --write-results`"
    )
