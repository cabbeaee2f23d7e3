"""The network-size factor ``d_theta L log d_theta`` of theorem_1 and theorem_2, measured on the
deep trainer.

The paper bounds the deep critic's error (``theorem_1``, ``theorem_2`` and the step of their
proofs that bounds ``||Q - Q_hat||_inf``) by
``O(nu_m sqrt(C) / (1-gamma) * sqrt((d_theta L log d_theta + log 1/rho) / |D|))``, with
``VCdim = O(d_theta L log d_theta)`` (Anthony and Bartlett) for a network of ``d_theta``
parameters and ``L`` layers. At a *fixed* ``|D|`` the bound's factor predicts that the error
grows like ``(d_theta L log d_theta)^(1/2)`` with the network's size. This module measures the
exponent of the deep IQL critic's error in ``x = d_theta L log d_theta``.

The procedure, fixed before any measurement was run:

* **Family.** One garnet CMDP (``S = 8, A = 3``, branching 3, one reward, ``gamma = 0.8``,
  generator seed 11), states as one-hot features, reward only (the IQL critic of eq_3/eq_4
  with ``xi = 0.7``).
* **Data.** Seed ``s`` draws one dataset of fixed size ``|D| = 300`` (``(s, a)`` uniform on
  ``S x A``, ``s' ~ P``; every pair is redrawn until the dataset visits all of them, so the
  empirical model is defined everywhere). The *same* datasets are used for every network
  size (common random numbers: the comparison across sizes is paired, the seed is the unit
  of independence, as in ``fitting``).
* **Trainer.** ``lexi_deep``'s ``IQLTrainer.critic_step`` (the Q step on eq_3, the V step
  on eq_4 towards the target Q, the Polyak update), full batch (the whole dataset every
  step: the gradient is the exact gradient of the empirical losses), Adam at
  ``critic_lr = 3e-3``, ``tau = 0.1``, one Q network (``twin_critics=False``, so the critic
  class is exactly one MLP, the class the VC bound is about), a fixed budget of ``steps``
  steps for every size; the seeds are the agents of one batched trainer (``n_agents``),
  each agent on its own dataset; the networks' initialisation is seeded by ``INIT_SEED``.
* **Sweep.** Widths ``(8, 16, 32, 64)`` at 2 hidden layers, and 1, 2, 3 hidden layers at
  width 32 (``ci``; ``thorough`` widens both axes, more seeds, more steps). ``d_theta`` =
  the parameters of the Q network (``sum_l (n_in n_out + n_out)``), ``L`` = its number of
  affine layers (hidden layers + 1), ``x = d_theta L ln d_theta``.
* **Quantities** (per seed and size; pairs = all of ``S x A``, all visited):
  ``E_est`` = ``sup_{s,a} |Q_deep - Q_iql|``, the deep critic against the exact IQL critic
  on the *true* model (``tabular_iql`` with the true ``pi_b``): the statistical error the
  bound is about (the quantity ``L_iql_est_sup_all`` of ``sweeps``, with the deep critic in
  place of the tabular one) -- the **headline** quantity; ``E_fit`` = ``sup |Q_deep -
  Q_iql_hat|`` against the exact empirical IQL fixed point on the same dataset
  (``tabular_iql`` on the empirical model with the empirical behaviour policy): the
  approximation/optimisation part; ``E_tab`` = ``sup |Q_iql_hat - Q_iql|``, the tabular
  estimation error (the same for every size: the floor an exactly fitted critic reaches).
  ``E_est_w``, the same as ``E_est`` averaged over ``S x A`` (the data law), supplementary.
* **Fit and verdict.** ``fitting.fit_exponent`` (log-log OLS of the seed-mean, seed
  bootstrap 95% CI) of each quantity in ``x``; the claim is the upper bound
  ``O(x^(1/2))``, decided by ``fitting.decide`` against ``p = +1/2``. The **headline**
  verdict is the worst of the two headline fits (``E_est`` over the width sweep, ``E_est``
  over the depth sweep); the pooled fit over all sizes and every ``E_fit`` / ``E_est_w``
  fit are supplementary.
* **How the factor compares** (``factor_comparison`` of each fit, rule fixed here):
  ``exceeds the factor`` if the CI lies above ``1/2`` (the verdict is ``inconsistent``);
  ``tight`` if the CI contains ``1/2``; ``loose`` if it lies in ``(0, 1/2)``; ``flat`` if it
  contains ``0`` (and lies below ``1/2``): the factor does not drive the error;
  ``opposite`` if it lies below ``0``: the error *falls* as the network grows (a valid
  upper bound whose factor points the wrong way at this ``|D|``).
* **Tightness.** The bound with constant 1 and ``rho`` dropped,
  ``r_max T sqrt(x / |D|)`` (``C = 1``, the most favourable value), beside each mean.

Determinism: torch runs with one thread inside the measurement (restored afterwards), the
data, initialisation and bootstrap are seeded, and the trainer is full batch, so the
numbers and verdicts are the same from run to run on one machine.
"""

from __future__ import annotations

import contextlib
import copy
import functools
import math
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from lexi_tabular import garnet, tabular_iql
from lexi_tabular.cmdp import TabularCMDP

from ..outputs import output_path, rel_path
from ..settings import profile_name
from .fitting import (
    RESULTS_DIR,
    Fit,
    fit_exponent,
    plot_fits,
    worst_verdict,
    write_json,
    write_rows,
)

__all__ = [
    "NETWORK_PROFILES",
    "NETWORK_CLAIMED",
    "NETWORK_COMPARISON_EXPECTED",
    "param_count",
    "network_factor",
    "factor_comparison",
    "network_runs",
    "measure_network_factor",
    "measured_network_factor",
    "synthetic_factor_fit",
]

NETWORK_CLAIMED = 0.5
CID = "thm1.network_factor"
STEM = "network_size"
XI = 0.7
INIT_SEED = 0
DATA_TAG = 7_012

#: Sizes of the sweep, by profile (``proofs_check.settings``); ``thorough`` widens it.
NETWORK_PROFILES: dict[str, dict[str, Any]] = {
    "ci": dict(
        garnet=dict(S=8, A=3, branching=3, gamma=0.8, seed=11),
        N=300,
        seeds=8,
        steps=800,
        lr=3e-3,
        tau=0.1,
        widths=(8, 16, 32, 64),
        width_depth=2,
        depths=(1, 2, 3),
        depth_width=32,
    ),
    "thorough": dict(
        garnet=dict(S=8, A=3, branching=3, gamma=0.8, seed=11),
        N=300,
        seeds=24,
        steps=3000,
        lr=3e-3,
        tau=0.1,
        widths=(4, 8, 16, 32, 64, 128),
        width_depth=2,
        depths=(1, 2, 3, 4, 5),
        depth_width=32,
    ),
}

#: The factor comparisons each headline fit may take under the ci profile (the verdict
#: recorded for ``thm1.network_factor`` is the ledger's ``expected``). Both headline CIs end
#: at 0, so the label ("flat" / "opposite") moves with rounding-level changes in the trainer,
#: which a training run amplifies (it differs between CPU kernel sets); the verdict, with CIs
#: far below +1/2, cannot. On the recording platform the exact labels are the tracked
#: evidence's (``test_results.py``).
NETWORK_COMPARISON_EXPECTED: dict[str, tuple[str, ...]] = {
    "width": ("flat", "opposite"),
    "depth": ("flat", "opposite"),
}


def param_count(obs_dim: int, n_actions: int, width: int, hidden_layers: int) -> int:
    """``d_theta`` of the discrete Q network ``obs_dim -> width^hidden_layers -> n_actions``:
    ``sum_l (n_in n_out + n_out)`` over its ``hidden_layers + 1`` affine layers."""
    dims = [obs_dim] + [width] * hidden_layers + [n_actions]
    return int(sum(a * b + b for a, b in zip(dims[:-1], dims[1:], strict=True)))


def network_factor(d_theta: int, n_layers: int) -> float:
    """``x = d_theta L ln d_theta``, the VC-dimension factor of theorem_1 / theorem_2."""
    return float(d_theta * n_layers * math.log(d_theta))


def factor_comparison(ci: tuple[float, float], p: float = NETWORK_CLAIMED) -> str:
    """The rule of the module docstring: ``exceeds the factor`` / ``tight`` / ``loose`` /
    ``flat`` / ``opposite``, for the CI of the exponent in ``x`` against the claimed ``p``."""
    lo, hi = ci
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return "undetermined"
    if lo > p:
        return "exceeds the factor"
    if lo <= p <= hi:
        return "tight"
    if lo > 0:
        return "loose"
    if hi >= 0:
        return "flat"
    return "opposite"


@contextlib.contextmanager
def _torch_threads(n: int) -> Iterator[None]:
    import torch

    old = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


@dataclass
class _Data:
    """The seeds' datasets (``(G, N)`` integer arrays) and their exact critics."""

    s: np.ndarray
    a: np.ndarray
    s2: np.ndarray
    Q_hat: np.ndarray  # (G, S, A) exact empirical IQL fixed point of each dataset
    Q_true: np.ndarray  # (S, A) exact IQL critic on the true model, true pi_b


def _draw(model: TabularCMDP, N: int, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """``(s, a)`` uniform, ``s' ~ P``; redrawn until every pair is visited."""
    S, A = model.S, model.A
    P = model.P_dense()
    for _ in range(1000):
        s, a = rng.integers(0, S, N), rng.integers(0, A, N)
        if np.unique(s * A + a).size == S * A:
            break
    else:  # pragma: no cover - N >> S A in every profile
        raise ValueError(f"|D| = {N} never covered all {S * A} pairs")
    cdf = P[s, a].cumsum(-1)
    s2 = np.minimum((rng.random(N)[:, None] > cdf).sum(-1), S - 1)
    return s, a, s2


def _datasets(model: TabularCMDP, prof: dict[str, Any]) -> _Data:
    S, A = model.S, model.A
    pi_b = np.full((S, A), 1.0 / A)
    Q_true = tabular_iql(model, pi_b, xi=XI).Q
    ss, aa, ss2, Qh = [], [], [], []
    for g in range(prof["seeds"]):
        rng = np.random.default_rng(np.random.SeedSequence([DATA_TAG, g]))
        s, a, s2 = _draw(model, prof["N"], rng)
        cnt = np.zeros((S, A, S))
        np.add.at(cnt, (s, a, s2), 1.0)
        n_sa = cnt.sum(-1)
        emp = TabularCMDP(
            P=cnt / n_sa[..., None], r=model.r, c=model.c, gamma=model.gamma, d0=model.d0
        )
        pb_hat = n_sa / n_sa.sum(1, keepdims=True)
        Qh.append(tabular_iql(emp, pb_hat, xi=XI).Q)
        ss.append(s)
        aa.append(a)
        ss2.append(s2)
    return _Data(np.stack(ss), np.stack(aa), np.stack(ss2), np.stack(Qh), Q_true)


def _train_size(
    model: TabularCMDP, data: _Data, width: int, depth: int, prof: dict[str, Any]
) -> np.ndarray:
    """Train one batched IQL critic (one agent per seed) and return its Q table ``(G, S, A)``."""
    import torch

    from lexi_deep import Batch, LexiSafeConfig, build_trainer

    G, N = data.s.shape
    S, A = model.S, model.A
    cfg = LexiSafeConfig(
        batch_size=N,
        hidden=width,
        n_layers=depth,
        gamma=model.gamma,
        critic_lr=prof["lr"],
        tau=prof["tau"],
        xi_reward=XI,
        twin_critics=False,
        n_agents=G,
        seed=INIT_SEED,
    )
    tr = build_trainer(cfg, obs_dim=S, action_dim=A, discrete=True, n_costs=0, algorithm="iql")
    eye = torch.eye(S)
    s, a, s2 = (torch.as_tensor(v, dtype=torch.int64) for v in (data.s, data.a, data.s2))
    r = torch.tensor(np.array(model.r), dtype=torch.float32)[s, a]
    batch = Batch(eye[s], a, r, torch.zeros(G, N, 1), eye[s2], torch.ones(G, N))
    for _ in range(prof["steps"]):
        tr.critic_step(batch)
    with torch.no_grad():
        Q = tr.critics.q(eye[None, None, None])  # (G, T=1, M=1, S, A)
    return Q[:, 0, 0].double().numpy()


@dataclass
class NetworkRuns:
    """Every size of the sweep: ``sizes[i] = (width, hidden_layers)``, ``d_theta``, ``L``,
    ``x``; quantity arrays ``(seeds, sizes)``; the tabular floor ``E_tab (seeds,)``."""

    sizes: list[tuple[int, int]]
    d_theta: list[int]
    L: list[int]
    x: np.ndarray
    Y: dict[str, np.ndarray]
    E_tab: np.ndarray
    rows: list[dict[str, Any]]
    seconds: float


def _sizes(prof: dict[str, Any]) -> list[tuple[int, int]]:
    out = [(w, prof["width_depth"]) for w in prof["widths"]]
    out += [(prof["depth_width"], d) for d in prof["depths"] if d != prof["width_depth"]]
    return sorted(set(out), key=lambda wd: (wd[1], wd[0]))


def network_runs(profile: str | None = None) -> NetworkRuns:
    """Run the sweep of the module docstring (one batched training per network size)."""
    prof = NETWORK_PROFILES[_profile(profile)]
    t0 = time.perf_counter()
    g = prof["garnet"]
    model = garnet(g["S"], g["A"], g["branching"], K=0, gamma=g["gamma"], rng=g["seed"])
    data = _datasets(model, prof)
    sizes = _sizes(prof)
    S, A = model.S, model.A
    E_tab = np.abs(data.Q_hat - data.Q_true[None]).max(axis=(1, 2))
    Y = {k: np.empty((prof["seeds"], len(sizes))) for k in ("E_est", "E_fit", "E_est_w")}
    rows: list[dict[str, Any]] = []
    d_th, Ls = [], []
    with _torch_threads(1):
        for j, (w, dep) in enumerate(sizes):
            Q = _train_size(model, data, w, dep, prof)
            d_th.append(param_count(S, A, w, dep))
            Ls.append(dep + 1)
            err_true = np.abs(Q - data.Q_true[None])
            Y["E_est"][:, j] = err_true.max(axis=(1, 2))
            Y["E_est_w"][:, j] = err_true.mean(axis=(1, 2))
            Y["E_fit"][:, j] = np.abs(Q - data.Q_hat).max(axis=(1, 2))
            for g in range(prof["seeds"]):
                rows.append(
                    dict(
                        seed=g,
                        width=w,
                        hidden_layers=dep,
                        d_theta=d_th[-1],
                        L=Ls[-1],
                        x=network_factor(d_th[-1], Ls[-1]),
                        **{k: float(v[g, j]) for k, v in Y.items()},
                        E_tab=float(E_tab[g]),
                    )
                )
    x = np.array([network_factor(d, L) for d, L in zip(d_th, Ls, strict=True)])
    return NetworkRuns(sizes, d_th, Ls, x, Y, E_tab, rows, time.perf_counter() - t0)


def _profile(profile: str | None) -> str:
    p = profile_name(profile)
    if p not in NETWORK_PROFILES:
        raise ValueError(f"profile = {p!r}: expected one of {sorted(NETWORK_PROFILES)}")
    return p


def _fit(runs: NetworkRuns, idx: Sequence[int], q: str, label: str, prof: dict) -> Fit:
    idx = sorted(idx, key=lambda j: runs.x[j])
    x = runs.x[idx]
    T = 1.0 / (1.0 - prof["garnet"]["gamma"])
    bound = 1.0 * T * np.sqrt(x / prof["N"])  # r_max = 1 for garnet rewards
    f = fit_exponent(
        x,
        runs.Y[q][:, idx],
        NETWORK_CLAIMED,
        name=f"{label}: {q} vs d L log d",
        knob="d_theta L log d_theta",
        bound=bound,
        extra=dict(
            regime="deep IQL critic, xi=0.7, full batch, fixed budget",
            quantity=q,
            sweep=label,
            sizes=[list(runs.sizes[j]) for j in idx],
            d_theta=[runs.d_theta[j] for j in idx],
            L=[runs.L[j] for j in idx],
            E_tab_mean=float(runs.E_tab.mean()),
        ),
    )
    f.extra["factor_comparison"] = factor_comparison(f.ci)
    ratio = np.asarray(f.mean) / bound
    f.extra["measured_over_bound"] = [float(ratio.min()), float(ratio.max())]
    return f


def _measure(profile: str) -> dict[str, Any]:
    from lexi_deep.device import platform_fingerprint

    prof = NETWORK_PROFILES[profile]
    runs = network_runs(profile)
    wd, dw = prof["width_depth"], prof["depth_width"]
    iw = [j for j, (w, d) in enumerate(runs.sizes) if d == wd and w in prof["widths"]]
    idp = [j for j, (w, d) in enumerate(runs.sizes) if w == dw and d in prof["depths"]]
    iall = list(range(len(runs.sizes)))
    head = [
        _fit(runs, iw, "E_est", f"widths at {wd} hidden layers", prof),
        _fit(runs, idp, "E_est", f"depths at width {dw}", prof),
    ]
    extra = [_fit(runs, iall, "E_est", "all sizes pooled", prof)]
    for q in ("E_fit", "E_est_w"):
        extra += [
            _fit(runs, iw, q, f"widths at {wd} hidden layers", prof),
            _fit(runs, idp, q, f"depths at width {dw}", prof),
        ]
    verdict = worst_verdict([f.verdict for f in head])
    table = [
        dict(
            width=w,
            hidden_layers=d,
            d_theta=runs.d_theta[j],
            L=runs.L[j],
            x=float(runs.x[j]),
            bound_factor=float(np.sqrt(runs.x[j])),
            bound_const1=float(np.sqrt(runs.x[j] / prof["N"]) / (1 - prof["garnet"]["gamma"])),
            **{f"{q}_mean": float(runs.Y[q][:, j].mean()) for q in ("E_est", "E_fit", "E_est_w")},
            **{
                f"{q}_se": float(runs.Y[q][:, j].std(ddof=1) / np.sqrt(runs.Y[q].shape[0]))
                for q in ("E_est", "E_fit", "E_est_w")
            },
        )
        for j, (w, d) in enumerate(runs.sizes)
    ]
    comparison = {
        "width": head[0].extra["factor_comparison"],
        "depth": head[1].extra["factor_comparison"],
    }
    figure = (
        "; ".join(
            f"{f.extra['sweep']}: exponent {f.slope:.3g} [{f.ci[0]:.3g}, {f.ci[1]:.3g}] in "
            f"d L log d vs claimed +1/2 -> {f.verdict} ({f.extra['factor_comparison']})"
            for f in head
        )
        + f"; tabular floor E_tab {runs.E_tab.mean():.3g}"
    )
    stem = f"rates/{profile}/{STEM}"
    plot = plot_fits(
        output_path(f"{stem}.png"),
        head + extra,
        f"{CID} ({profile}): deep IQL critic error vs network size at |D| = {prof['N']}; "
        f"headline {verdict}",
        roles=["headline"] * len(head) + ["supplementary"] * len(extra),
    )
    csv = write_rows(output_path(f"{stem}_runs.csv"), runs.rows)
    res: dict[str, Any] = dict(
        id=CID,
        verdict=verdict,
        regime="deep IQL critic (xi = 0.7) on one garnet, fixed |D|, width and depth sweeps",
        figure=figure,
        factor_comparison=comparison,
        claimed_exponent=NETWORK_CLAIMED,
        table=table,
        E_tab=dict(
            mean=float(runs.E_tab.mean()),
            se=float(runs.E_tab.std(ddof=1) / np.sqrt(runs.E_tab.size)),
        ),
        components=[dict(role="headline", **f.as_dict()) for f in head]
        + [dict(role="supplementary", **f.as_dict()) for f in extra],
        settings={k: (list(v) if isinstance(v, tuple) else v) for k, v in prof.items()},
        profile=profile,
        seconds=runs.seconds,
        platform=platform_fingerprint(),
    )
    ev = output_path(f"{stem}.json")
    # named by their place in the tracked layout, wherever this run wrote them (``written``)
    tracked = RESULTS_DIR / profile / STEM
    res.update(
        evidence=rel_path(f"{tracked}.json"),
        plot=rel_path(f"{tracked}.png"),
        csv=rel_path(f"{tracked}_runs.csv"),
        written=dict(evidence=str(ev), plot=str(plot), csv=str(csv)),
    )
    write_json(ev, res)
    return res


@functools.cache
def _cached(profile: str) -> dict[str, Any]:
    return _measure(profile)


def measured_network_factor(profile: str | None = None) -> dict[str, Any]:
    """``measure_network_factor(profile)`` computed once per process and profile (a deep
    copy)."""
    return copy.deepcopy(_cached(_profile(profile)))


def measure_network_factor(profile: str | None = None) -> dict[str, Any]:
    """``thm1.network_factor``: the exponent of the deep critic's error in ``d_theta L log
    d_theta`` at fixed ``|D|`` against the bound's ``+1/2`` (module docstring), with ``id``,
    ``verdict``, ``figure``, ``evidence``, ``plot``, ``csv``, ``regime``, ``components``,
    ``table`` (per size: ``d_theta``, ``L``, error means and standard errors, the bound's
    factor), ``factor_comparison`` and ``seconds``. Cached per process."""
    return measured_network_factor(profile)


def synthetic_factor_fit(
    x: Sequence[float],
    exponent: float,
    *,
    seeds: int = 8,
    noise: float = 0.1,
    rng: Any = 0,
    claimed: float = NETWORK_CLAIMED,
) -> Fit:
    """A control for the machinery: ``Y = x^exponent * exp(noise Z)`` (``Z`` standard normal,
    one row per seed) fitted in ``x`` against ``claimed`` exactly as the measurement is
    (``fit_exponent`` + ``decide`` + ``factor_comparison``). With ``exponent = 1`` against
    ``+1/2`` it must come out ``inconsistent``; with ``exponent = 1/2``, ``consistent``."""
    gen = np.random.default_rng(rng)
    x = np.asarray(x, dtype=np.float64)
    Y = x[None] ** exponent * np.exp(noise * gen.standard_normal((seeds, x.size)))
    f = fit_exponent(
        x,
        Y,
        claimed,
        name=f"synthetic (d L log d)^{exponent:g}",
        knob="d_theta L log d_theta",
        extra=dict(regime="synthetic", quantity=f"x^{exponent:g} lognormal"),
    )
    f.extra["factor_comparison"] = factor_comparison(f.ci, claimed)
    return f
