"""lemma_1's rate on CMDP instances that hypothesis draws: a rate claim must hold on every
instance the strategies can produce.

The procedure:

* **Instance.** ``(m, pi_b, pi)``: ``m`` from :func:`lexi_tabular.strategies.cmdps` (2-4
  states, 1-3 actions, no costs, ``0.3 <= gamma <= 0.9``, rows of ``P`` with or without
  exact zeros; one state or ``gamma = 0`` makes ``Q_hat`` exact, which tests nothing),
  ``pi_b`` from
  :func:`~lexi_tabular.strategies.policies` with ``min_prob = 0.1`` (every action at every
  state, so assumption_1 holds for every ``pi``), ``pi`` any policy.
* **Quantity** (limit regime of ``lemma_1``): ``E_{d^pi}|Q^pi - Q_hat|`` with ``Q_hat`` the
  exact ``Q^pi`` of the empirical model (unseen pairs pessimistic self-loops), the reward
  signal. Values below ``ZERO_ABS`` (1e-10, far above float64 rounding at these sizes) count
  as 0: deterministic rows are estimated exactly once seen.
* **Data.** i.i.d. sampling (the analysis' model, ``sample_dataset(mode="iid")``), drawn
  through its sufficient statistics: ``n(s, a) ~ Multinomial(|D|, d^{pi_b})`` and
  ``n(s, a, .) ~ Multinomial(n(s, a), P(s, a, .))``, the same law as the counts of an iid
  dataset, at a cost that does not grow with ``|D|``.
* **Sizes.** ``n1 = max(N_MIN, ceil(MIN_COUNT / min d^{pi_b}))`` over the support of
  ``d^{pi_b}`` (every supported pair seen ``MIN_COUNT = 50`` times on average: the regime
  the ``|D|^-1/2`` describes, past the plateau of never-seen pairs), ``n1 <= N_MAX``, and
  ``4 n1``, ``16 n1``.
* **Seeds.** ``SEEDS = 32`` fixed seeds per instance (``SeedSequence([seed, size index])``).
* **Fit and rule.** :func:`fitting.fit_exponent` (log-log OLS of the seed mean, 95%
  seed-bootstrap CI). A *violation* is a CI whose lower end exceeds ``-1/2 + ALLOWANCE``
  (``ALLOWANCE = 0.1``): the error shrinks by less than ``16^0.4 = 3.0`` from ``n1`` to
  ``16 n1`` where the claim implies ``4``, beyond the CI. (The allowance absorbs the
  one-sided 2.5% false-alarm rate of a 95% CI over the dozens of instances searched.)
* **Search.** :func:`proofs_check.search.adversarial_search` with the gap
  ``(CI low, -1/2 + ALLOWANCE)`` (a quantity that vanishes faster than any power, a CI low
  of ``-inf`` or no exponent with the zeros at the large end, enters as the finite
  ``VANISHING`` exponent; an undefined CI is a NaN gap, which the search raises as an error
  naming the instance), a fixed key (same examples in every process under the
  derandomized ``ci`` profile); a violation is shrunk by hypothesis and saved as JSON under
  ``rates/counterexamples/`` of the run's results directory (the tracked
  ``results/rates/counterexamples/`` with ``LEXISAFE_WRITE_COUNTEREXAMPLES=1``). Budget:
  ``BUDGET[profile]`` examples.
* **Negative control.** The same check on a deliberately biased estimator (``Q_hat`` of
  the empirical model with 10% of every row's mass moved to a uniform row): its error
  converges to the bias, not to 0, so the search must find a violation.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp
from hypothesis import strategies as st

from lexi_tabular import evaluate, evaluate_nu
from lexi_tabular.cmdp import TabularCMDP
from lexi_tabular.data import EmpiricalModel
from lexi_tabular.strategies import cmdps, policies

from ..exact import example_from_json, example_to_json
from ..outputs import atomic_write_text, counterexample_path
from ..search import SearchResult, adversarial_search
from .fitting import RESULTS_DIR, Fit, fit_exponent

__all__ = [
    "ALLOWANCE",
    "SEEDS",
    "MIN_COUNT",
    "BUDGET",
    "COUNTEREXAMPLES_DIR",
    "counts_model",
    "lemma1_instances",
    "lemma1_rate_fit",
    "lemma1_rate_gap",
    "search_lemma1",
    "save_counterexample",
    "recheck",
]

ALLOWANCE = 0.1
SEEDS = 32
MIN_COUNT = 50
N_MIN = 1_000
N_MAX = 10_000_000
ZERO_ABS = 1e-10
BIAS_MIX = 0.1
BUDGET = {"ci": 30, "thorough": 300}
#: The exponent the search's gap gives a quantity that vanishes faster than any power (the
#: search takes finite gaps only; any number this far below the threshold decides alike).
VANISHING = -10.0
#: The tracked, stored counterexamples of the drawn-instance search (read and re-checked by
#: every run; written only with ``LEXISAFE_WRITE_COUNTEREXAMPLES=1``, ``proofs_check.outputs``).
COUNTEREXAMPLES_DIR = RESULTS_DIR / "counterexamples"
CLAIM = "lemma1.statement.drawn_instances"
CONTROL = "control.lemma1_biased_fqe"


def counts_model(cmdp: TabularCMDP, pi_b: np.ndarray, n: int, rng: Any) -> EmpiricalModel:
    """The empirical model of ``n`` i.i.d. transitions ``(s, a) ~ d^{pi_b}``, ``s' ~ P``,
    drawn through its counts (module docstring); rewards are ``r`` where seen, ``d0_hat = d0``.
    """
    rng = np.random.default_rng(rng)
    S, A = cmdp.S, cmdp.A
    d = evaluate(cmdp, pi_b).occupancy.reshape(-1)
    d = np.clip(d, 0.0, None)
    counts = rng.multinomial(int(n), d / d.sum()).astype(np.float64)
    P = cmdp.P_dense().reshape(S * A, S)
    P = P / P.sum(axis=1, keepdims=True)
    nxt = rng.multinomial(counts.astype(np.int64), P).astype(np.float64)
    seen = counts > 0
    r_hat = np.where(seen, cmdp.r.reshape(-1), 0.0).reshape(S, A)
    c_hat = np.where(seen[None], cmdp.c.reshape(cmdp.K, S * A), 0.0).reshape(cmdp.K, S, A)
    return EmpiricalModel(
        counts=counts.reshape(S, A),
        next_counts=sp.csr_matrix(nxt),
        r_hat=r_hat,
        c_hat=c_hat,
        d0_hat=np.asarray(cmdp.d0, dtype=np.float64),
        gamma=float(cmdp.gamma),
    )


@st.composite
def lemma1_instances(draw) -> dict[str, Any]:
    """``{"m", "pi_b", "pi"}`` as in the module docstring."""
    zeros = draw(st.booleans())
    m = draw(
        cmdps(
            min_S=2,
            max_S=4,
            min_A=1,
            max_A=3,
            min_K=0,
            max_K=0,
            min_gamma=0.3,
            max_gamma=0.9,
            allow_zeros=zeros,
        )
    )
    pi_b = draw(policies(m.S, m.A, min_prob=0.1))
    pi = draw(policies(m.S, m.A))
    return {"m": m, "pi_b": pi_b, "pi": pi}


def _sizes(m: TabularCMDP, pi_b: np.ndarray) -> np.ndarray:
    d = evaluate(m, pi_b).occupancy
    dmin = float(d[d > 1e-15].min())
    n1 = int(min(N_MAX, max(N_MIN, np.ceil(MIN_COUNT / dmin))))
    return np.array([n1, 4 * n1, 16 * n1])


def _q_hat(emp: EmpiricalModel, m: TabularCMDP, pi: np.ndarray, biased: bool) -> np.ndarray:
    M = emp.to_cmdp(gamma=m.gamma)
    if biased:  # the negative control: a fixed 10% pull of every row towards uniform
        P = (1 - BIAS_MIX) * M.P_dense() + BIAS_MIX / m.S
        M = M.replace(P=P)
    return evaluate_nu(M, pi, M.r)[1]


def lemma1_rate_fit(example: dict[str, Any], *, biased: bool = False) -> Fit:
    """The error at ``n1, 4 n1, 16 n1`` over ``SEEDS`` fixed seeds and its fitted exponent."""
    m, pi_b, pi = example["m"], np.asarray(example["pi_b"]), np.asarray(example["pi"])
    N = _sizes(m, pi_b)
    _, Q_pi = evaluate_nu(m, pi, m.r)
    d_pi = evaluate(m, pi).occupancy
    Y = np.zeros((SEEDS, N.size))
    for s in range(SEEDS):
        for k, n in enumerate(N):
            emp = counts_model(m, pi_b, int(n), np.random.SeedSequence([s, k]))
            Y[s, k] = float(np.sum(d_pi * np.abs(Q_pi - _q_hat(emp, m, pi, biased))))
    Y[Y < ZERO_ABS] = 0.0
    return fit_exponent(
        N,
        Y,
        -0.5,
        name=f"drawn instance (S={m.S}, A={m.A}, gamma={m.gamma:.3g}) E_d^pi|Q - Q_hat| vs |D|",
        knob="|D|",
        extra=dict(regime="limit: exact FQE on the empirical model", biased=biased),
    )


def _violation_gap(fit: Fit) -> tuple[float, float]:
    """``(CI low, -1/2 + ALLOWANCE)``; a vanishing quantity (CI low ``-inf``, or too few
    positive points with the zeros at the large end: ``consistent``) has CI low
    :data:`VANISHING`; an undefined CI stays NaN (an error of the search, not a pass)."""
    lo = float(fit.ci[0])
    if np.isneginf(lo) or (np.isnan(lo) and fit.verdict == "consistent"):
        lo = VANISHING
    return lo, -0.5 + ALLOWANCE


def lemma1_rate_gap(example: dict[str, Any], backend: Any = None) -> tuple[float, float]:
    """``(CI low, -1/2 + ALLOWANCE)``: a violation when the first exceeds the second."""
    return _violation_gap(lemma1_rate_fit(example))


def _biased_gap(example: dict[str, Any], backend: Any = None) -> tuple[float, float]:
    return _violation_gap(lemma1_rate_fit(example, biased=True))


def search_lemma1(profile: str = "ci", *, biased: bool = False) -> SearchResult:
    """Search the drawn instances for a violation (the control: of the biased estimator)."""
    gap = _biased_gap if biased else lemma1_rate_gap
    key = CONTROL if biased else CLAIM
    n = BUDGET[profile] if not biased else max(5, BUDGET[profile] // 3)
    return adversarial_search(lemma1_instances(), gap, max_examples=n, tol=0.0, key=key)


def save_counterexample(name: str, res: SearchResult, *, biased: bool) -> Path:
    """Write a found violation as JSON (the instance, the fit): to ``COUNTEREXAMPLES_DIR``
    with ``LEXISAFE_WRITE_COUNTEREXAMPLES=1``, else to the run's results directory
    (``outputs.counterexample_path``); returns the path written."""
    if res.counterexample is None:
        raise ValueError("no counterexample to save")
    fit = lemma1_rate_fit(res.counterexample, biased=biased)
    path = counterexample_path(name, COUNTEREXAMPLES_DIR)
    data = {
        "claim": name,
        "biased": biased,
        "rule": f"violation iff CI low > -0.5 + {ALLOWANCE}",
        "example": example_to_json(res.counterexample),
        "ci": list(fit.ci),
        "slope": fit.slope,
        "x": fit.x,
        "mean": fit.mean,
    }
    return atomic_write_text(path, json.dumps(data, indent=1))


def recheck(path: Path) -> tuple[bool, Fit]:
    """Reload a saved counterexample and re-run its check: ``(still violated, fit)``."""
    data = json.loads(Path(path).read_text())
    ex = example_from_json(data["example"])
    fit = lemma1_rate_fit(ex, biased=bool(data["biased"]))
    lo, thr = _violation_gap(fit)
    return lo > thr, fit
