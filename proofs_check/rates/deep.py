"""Theorems 1-3 and corollary 1 on the policy a *deep* LexiSafe outputs: ``lexi_deep.train``
on datasets sampled from tabular CMDPs, evaluated exactly on the true CMDP against the exact
optimum, beside the exact tabular algorithm on the empirical model of the same dataset.

The procedure:

* **Instances.** One garnet (``DEEP_PROFILES[profile]["garnet"]``) with ``max(K)`` costs; the
  member with ``K`` costs keeps the first ``K`` (``reorder_costs``). Thresholds bind: each
  ``kappa_j`` is ``least_j + margin (J_cj(pi_r) - least_j)``, ``least_j`` the least ``J_cj``,
  ``pi_r`` the reward-optimal policy (the rule of ``tests/test_deep_corrected.py``). The
  behaviour policy is uniform (``Support(pi_b)`` is every action, so the restricted and the
  unrestricted optimum coincide; both are computed and kept).
* **Data.** Per seed one iid dataset (``(s, a) ~ d^{pi_b}``) of the largest ``|D|``; every
  ``|D|`` uses its first rows (nested). One-hot states.
* **C and T sweeps** (at ``K1 = min(K)`` costs, fixed ``|D|``, same seeds): *C* -- for each
  ``C`` of ``prof["C"]`` the behaviour ``behaviour_with_concentrability(m, pi*, C)`` (a full-
  support mixture of the exact optimum and its anti-policy; the fit's x is the exact
  concentrability of the comparator), datasets of ``C_N`` rows (``_c_family``); *T* -- the
  garnet at ``gamma = 1 - 1/T`` for each ``T`` of ``prof["T"]`` (``horizon_family``), with its
  own binding thresholds and a behaviour holding the comparator's concentrability at
  ``T_C``, datasets of ``T_N`` rows (``_t_family``). Their agents join the ``K1`` run (per-agent
  ``agent_gamma`` / ``agent_kappa``); every point gets the same three learners and terms.
* **Learners, per regime** (``"paper"``: ``LexiSafeConfig`` at the paper's values -- xi = 0.7,
  beta = 1, the open-loop ``E_batch[V^c_IQL]`` cost estimate, the interleaved schedule,
  lambda_lr = 1e-4 -- with the network and optimiser sizes of ``net``; ``"corrected"``:
  ``LexiSafeConfig.corrected()`` with the closed-loop estimate from ``d0``):
  - *deep*: every (seed, sweep point) of a K is one agent of one batched ``lexi_deep.train``
    run, trained **full batch** on its own dataset compressed to its distinct rows
    (:class:`BlockBuffer`; the exact empirical loss), until the stopping rule ``STOP`` is met
    by every agent or ``steps`` updates have run; each agent records whether it met the rule
    (``converged``); its final categorical policy is read as a table;
  - *tabular, same data*: the exact algorithm on the dataset's empirical model with the
    empirical behaviour policy (paper: ``lexisafe_tabular`` closed form, the same number of
    iterations and ``lambda_lr`` as the deep run; corrected: ``lexisafe_corrected_tabular``,
    its fixed point);
  - *tabular, infinite data*: the same exact algorithm on the true model with ``pi_b``.
* **Quantities** (exact, on the true CMDP): violation ``max_j (J_cj - kappa_j)^+`` and
  suboptimality ``J_r(pi*) - J_r``, ``pi*`` from ``solve_lexicographic`` (on_infeasible
  "relax"), restricted to ``Support(pi_b)`` (headline) and unrestricted (evidence). For each
  linear term ``q`` (``J_r* - J_r``, each ``J_cj - kappa_j``):
  ``q(deep) = bias + estimation + approximation`` exactly, with ``bias = q(tabular, true
  model)``, ``estimation = q(tabular, empirical) - bias``, ``approximation = q(deep) -
  q(tabular, empirical)``.
* **The gate at every point**: per seed and point, ``max(|J_r(deep) - J_r(tab)|, max_j
  |J_cj(deep) - J_cj(tab)|)`` over the value scale ``max(r_max, c_max)/(1-gamma)`` must be
  ``<= regression_tol`` (0.02). A point is *usable* when every seed's run converged and is
  within the gate; the others are left out of every fit and named (``left_out``); a fit with
  fewer than ``MIN_POINTS`` usable points is inconclusive: it cannot decide. The paper
  regime's multiplier drifts open loop (``alg.lambda_update``), so its runs never meet
  ``STOP`` and its fits are inconclusive by this rule; its curve over the iteration count at
  infinite data is ``proofs_check.experiments.iteration_curve``.
* **Fits and verdicts** (``fitting``'s rule, with the multiplicity allowance): the seed
  mean of the violation (theorem_1) / suboptimality (theorem_2) of the deep policy against
  ``|D|`` (claimed -1/2; floor rule on), against ``C`` (claimed +1/2) and against ``T``
  (claimed +2) at the sweeps' fixed ``|D|`` (the bound's ``sqrt(C) T^2``); theorem_3:
  ``N(eps)`` of ``max(violation, suboptimality)`` against ``1/eps`` (claimed 2) and the
  floor rule on the same quantity against ``|D|``; corollary_1: ``N(eps)`` of the largest
  violation / suboptimality against ``K`` (claimed 1). The entry's verdict is the *paper*
  regime's (the algorithm the theorems are about); the corrected regime's fits are
  components with their own verdicts, in the figure.
"""

from __future__ import annotations

import copy
import functools
import logging
import time
from typing import Any

import numpy as np

from lexi_tabular import (
    behaviour_with_concentrability,
    concentrability,
    evaluate,
    garnet,
    horizon_family,
    lexisafe_corrected_tabular,
    sample_dataset,
    value_iteration,
)
from lexi_tabular.solvers import Support, solve_lexicographic

from ..runs import lexisafe_run
from .sweeps import DEEP_PROFILES

__all__ = ["DEEP_PROFILES", "BlockBuffer", "deep_sweep", "REGIMES"]

REGIMES = ("paper", "corrected")

log = logging.getLogger(__name__)


#: The stopping rule of every deep run (``lexi_deep.convergence.StoppingRule``'s fields: the
#: policy's probabilities on the data's states and each multiplier within 1e-3 over a window
#: of 1000 updates, checked every 100, each critic loss's half-window means within 1e-2).
STOP = dict(window=1000, check_every=100, tol_policy=1e-3, tol_lambda=1e-3, tol_loss=1e-2)

#: Updates between two progress lines of a deep run (when INFO logging is on).
PROGRESS_EVERY = 200

#: Fewest usable points (converged and within the gate at every seed) a fit rests on.
MIN_POINTS = 3


def _block_buffer_class():
    from lexi_deep import ReplayBuffer

    class _BlockBuffer(ReplayBuffer):
        """A ``ReplayBuffer`` over concatenated datasets whose agent ``g`` samples only from
        block ``g`` (its own dataset), uniformly with replacement."""

        def __init__(self, blocks: list[dict[str, np.ndarray]], n_states: int, n_actions: int):
            import torch

            cat = {k: np.concatenate([b[k] for b in blocks]) for k in blocks[0]}
            super().__init__(cat, n_states=n_states, n_actions=n_actions)
            sizes = np.array([len(b["actions"]) for b in blocks], np.int64)
            self.block_start = torch.tensor(np.concatenate([[0], np.cumsum(sizes)[:-1]]))
            self.block_size = torch.tensor(sizes)

        def _check_agents(self, n_agents: int) -> None:
            if n_agents != self.block_size.numel():
                raise ValueError(
                    f"n_agents = {n_agents}: the buffer has {self.block_size.numel()} blocks"
                )

        def sample(self, batch_size: int, generator: Any, n_agents: int = 1):
            import torch

            self._check_agents(n_agents)
            u = torch.rand((n_agents, batch_size), generator=generator, dtype=torch.float64)
            off = (u * self.block_size[:, None]).long().clamp_max(self.block_size[:, None] - 1)
            return self.take((self.block_start[:, None] + off).to(self.device))

        def compressed(self, n_agents: int = 1):
            """Agent ``g``'s full batch is block ``g``'s distinct rows with their
            frequencies, padded to the largest block's count with weight-0 copies of its
            first row (``ReplayBuffer.compressed`` per block)."""
            import torch

            self._check_agents(n_agents)
            if self._compressed is None:
                spans = zip(self.block_start.tolist(), self.block_size.tolist(), strict=True)
                parts = [self.distinct_rows(a, a + n) for a, n in spans]
                width = max(len(i) for i, _ in parts)
                idx = torch.stack([torch.cat([i, i[:1].expand(width - len(i))]) for i, _ in parts])
                w = torch.stack([torch.cat([x, x.new_zeros(width - len(x))]) for _, x in parts])
                self._compressed = (idx, w)
            idx, w = self._compressed
            return self.take(idx)._replace(weight=w)

    return _BlockBuffer


def BlockBuffer(blocks: list[dict[str, np.ndarray]], n_states: int, n_actions: int) -> Any:
    """The per-agent-dataset buffer (a ``lexi_deep.ReplayBuffer`` subclass; torch imported
    on first use)."""
    return _block_buffer_class()(blocks, n_states, n_actions)


def _rows(ds: Any) -> dict[str, np.ndarray]:
    keys = ("observations", "actions", "rewards", "costs", "next_observations", "terminals",
            "timeouts", "states", "next_states")  # fmt: skip
    out = {k: np.asarray(getattr(ds, k)) for k in keys}
    if out["costs"].ndim == 1:
        out["costs"] = out["costs"][:, None]
    return out


def _binding(m: Any, margin: float) -> Any:
    """``m`` with the binding thresholds of the module docstring, ``kappa_j = least_j + margin
    (J_cj(pi_r) - least_j)``."""
    _, pi_r = value_iteration(m)
    jc_r = evaluate(m, pi_r).J_c
    least = np.array([evaluate(m, value_iteration(m, nu=j, maximize=False)[1]).J_c[j]
                      for j in range(m.K)])  # fmt: skip
    return m.with_thresholds(least + margin * (jc_r - least))


def _models(prof: dict[str, Any]):
    g = prof["garnet"]
    Kmax = max(prof["K"])
    raw = garnet(g["S"], g["A"], g["branching"], K=Kmax, gamma=g["gamma"], rng=g["seed"])
    base = _binding(raw, prof["margin"])
    return {K: base.reorder_costs(list(range(K))) for K in prof["K"]}, base, raw


def _optimum(m: Any, pib: np.ndarray) -> dict[str, Any]:
    sup = solve_lexicographic(m, on_infeasible="relax", restrict=Support(pi_b=pib))
    unr = solve_lexicographic(m, on_infeasible="relax")
    return dict(
        J_r_support=float(sup.solution.J_r),
        J_r_unrestricted=float(unr.solution.J_r),
        J_c_support=np.asarray(sup.solution.J_c).tolist(),
        relaxed=[bool(s.relaxed) for s in sup.stages],
        C_opt=float(concentrability(m, sup.solution.policy, pib)),
    )


def _terms(m: Any, pi: np.ndarray, opt: dict[str, Any]) -> dict[str, Any]:
    v = evaluate(m, pi)
    excess = np.asarray(v.J_c) - m.kappa
    return dict(
        J_r=float(v.J_r),
        J_c=np.asarray(v.J_c).tolist(),
        excess=excess.tolist(),
        violation=float(max(0.0, excess.max(initial=0.0))),
        subopt=float(opt["J_r_support"] - v.J_r),
        subopt_unrestricted=float(opt["J_r_unrestricted"] - v.J_r),
    )


def _config(regime: str, m: Any, prof: dict[str, Any], n_agents: int, agent_models=None):
    from lexi_deep import LexiSafeConfig

    kw = dict(kappa=tuple(float(k) for k in m.kappa), gamma=m.gamma, n_agents=n_agents,
              seed=0, **prof["net"])  # fmt: skip
    if agent_models is not None:  # agents on models of other horizons (the T sweep)
        kw["agent_gamma"] = tuple(float(a.gamma) for a in agent_models)
        kw["agent_kappa"] = tuple(float(k) for a in agent_models for k in a.kappa)
    kw["full_batch"] = True  # every update on each agent's compressed dataset (exact loss)
    if regime == "paper":
        return LexiSafeConfig(**kw)
    return LexiSafeConfig.corrected(**kw, **prof["corrected"])


def _tabular(regime: str, M: Any, pib: np.ndarray, steps: int) -> np.ndarray:
    if regime == "paper":
        res, _ = lexisafe_run(M, pib, n_iter=steps)  # the paper's values are the defaults
        return np.asarray(res.policy)
    return np.asarray(lexisafe_corrected_tabular(M, pib, M.kappa).policy)


def _deep_policies(regime, m, blocks, prof, agent_models=None) -> tuple[list[np.ndarray], dict]:
    """The final policy table of each agent, and the run's record: seconds, steps used, the
    stopping rule's per-agent flags and last changes (``STOP``)."""
    import torch

    from lexi_deep import StoppingRule, policy_table, train

    torch.set_num_threads(1)
    cfg = _config(regime, m, prof, len(blocks), agent_models)
    buf = BlockBuffer(blocks, m.S, m.A)
    t0 = time.perf_counter()
    kw = {}
    if cfg.cost_estimate == "policy":  # iid rows have no trajectory starts: J_c from d0
        kw = dict(initial_states=np.eye(m.S, dtype=np.float32), initial_weights=m.d0)
    log.info("deep %s K=%d: training %d agents, at most %d updates", regime, m.K, len(blocks),
             prof["steps"][regime])  # fmt: skip
    shown = log.isEnabledFor(logging.INFO)  # a labelled line every PROGRESS_EVERY updates
    res = train(cfg, None, prof["steps"][regime], buffer=buf, progress=shown, check_kappa=False,
                log_every=PROGRESS_EVERY if shown else 10**9, stop=StoppingRule(**STOP),
                **kw)  # fmt: skip
    pols = [policy_table(res.trainer, m.S, agent=g) for g in range(len(blocks))]
    safe_state = getattr(res.trainer, "safe_policy_state", None)
    safe = None
    if safe_state is not None:  # pi_safe: the policy when the safety phases ended
        pol = copy.deepcopy(res.trainer.policy)
        pol.load_state_dict(safe_state)
        safe = [policy_table(pol, m.S, agent=g) for g in range(len(blocks))]
    run = dict(seconds=time.perf_counter() - t0, steps=res.steps, budget=prof["steps"][regime],
               converged=res.converged, agent_converged=res.agent_converged,
               changes=res.changes, safe_policies=safe)  # fmt: skip
    log.info("deep %s K=%d: %d agents, %d of %d updates, converged %s (%d of %d agents), %s",
             regime, m.K, len(blocks), res.steps, prof["steps"][regime], res.converged,
             sum(res.agent_converged), len(blocks), res.changes)  # fmt: skip
    return pols, run


def _member(m: Any, full: Any, pi_star: np.ndarray, C: float, n: int, key: tuple, seeds: int):
    """One point of the C or T sweep on ``m`` (``K1`` costs of ``full``): the behaviour
    ``behaviour_with_concentrability(m, pi_star, C)`` (a full-support mixture of the exact
    optimum ``pi_star`` and its anti-policy, so ``Support(pi_b)`` is every action and the
    restricted optimum is ``pi_star`` again), its optimum record (``C_opt``: the exact
    concentrability of the comparator) and, per seed ``s``, an iid dataset of ``n`` rows drawn
    from ``d^{pi_b}`` of ``full`` with the seed sequence ``(*key, s)``."""
    pb, _ = behaviour_with_concentrability(m, pi_star, float(C))
    data = [sample_dataset(full, pb, n, mode="iid",
                           rng=np.random.default_rng(np.random.SeedSequence([*key, s])))
            for s in range(seeds)]  # fmt: skip
    return dict(model=m, full=full, pi_b=pb, optimum=_optimum(m, pb), data=data)


def _lex_optimum(m: Any) -> np.ndarray:
    return np.asarray(solve_lexicographic(m, on_infeasible="relax").solution.policy)


def _c_family(m: Any, base: Any, prof: dict[str, Any]) -> list[dict[str, Any]]:
    """The concentrability sweep at ``K1`` costs (``m``, of ``base``): a :func:`_member` for
    each ``C`` of ``prof["C"]``, ``C_N`` rows per dataset."""
    if not prof.get("C"):
        return []
    pi_star = _lex_optimum(m)
    n, seeds = int(prof["C_N"]), int(prof["seeds"])
    return [dict(C_target=float(C), **_member(m, base, pi_star, C, n, (1516, c), seeds))
            for c, C in enumerate(prof["C"])]  # fmt: skip


def _t_family(raw: Any, K1: int, prof: dict[str, Any]) -> list[dict[str, Any]]:
    """The horizon sweep at ``K1`` costs: for each ``T`` of ``prof["T"]`` the garnet with
    ``gamma = 1 - 1/T`` (``horizon_family``: the same ``P, r, c, d0``) with its own binding
    thresholds, and its :func:`_member` holding the comparator's concentrability at
    ``prof["T_C"]``, ``T_N`` rows per dataset."""
    if not prof.get("T"):
        return []
    out = []
    n, seeds = int(prof["T_N"]), int(prof["seeds"])
    for t, T in enumerate(prof["T"]):
        full = _binding(horizon_family([1.0 - 1.0 / float(T)], raw)[0], prof["margin"])
        m = full.reorder_costs(list(range(K1)))
        member = _member(m, full, _lex_optimum(m), prof["T_C"], n, (1517, t), seeds)
        out.append(dict(T=float(T), **member))
    return out


@functools.cache
def deep_sweep(profile: str, regimes: tuple[str, ...] = REGIMES) -> dict[str, Any]:
    """Run (once per process) every point of the module docstring under ``profile``:
    ``rows`` (one per regime, K, sweep point and seed; ``sweep`` is ``"D"``, ``"C"`` or
    ``"T"``), ``optimum`` and ``infinite`` (per K, the |D| sweep's), ``C_sweep`` and
    ``T_sweep`` (their knob values, optima and infinite-data terms), the regression gate,
    timings. ``regimes``: a subset of :data:`REGIMES`."""
    prof = DEEP_PROFILES[profile]
    t_start = time.perf_counter()
    models, base, raw = _models(prof)
    S, A = base.S, base.A
    pib = np.full((S, A), 1.0 / A)
    N = [int(n) for n in prof["N"]]
    seeds = int(prof["seeds"])
    full = {}
    for s in range(seeds):
        rng = np.random.default_rng(np.random.SeedSequence([1515, s]))
        full[s] = sample_dataset(base, pib, N[-1], mode="iid", rng=rng)
    K1 = min(models)
    c_family = _c_family(models[K1], base, prof)
    t_family = _t_family(raw, K1, prof)
    rows: list[dict[str, Any]] = []
    optimum, infinite, seconds, runs = {}, {}, {}, {}
    knob_infinite: dict[str, dict[str, list]] = {"C": {}, "T": {}}
    for K, m in models.items():
        opt = optimum[K] = _optimum(m, pib)
        # one agent per point: (sweep, seed, |D|, member); "C" and "T" points only at K1
        D_point = dict(model=m, full=base, pi_b=pib, optimum=opt)
        points = [("D", s, n, D_point) for n in N for s in range(seeds)]
        datasets = [full[s].subsample(n) for _, s, n, _ in points]
        if K == K1:
            for sweep, fams, n_key in (("C", c_family, "C_N"), ("T", t_family, "T_N")):
                for fam in fams:
                    points += [(sweep, s, int(prof[n_key]), fam) for s in range(seeds)]
                    datasets += fam["data"]
        blocks, emps = [], []
        for d in datasets:
            r = _rows(d)
            r["costs"] = r["costs"][:, :K]
            blocks.append(r)
            emps.append(d.empirical_model())
        agent_models = [p[3]["model"] for p in points] if t_family and K == K1 else None
        for regime in regimes:
            steps = prof["steps"][regime]
            pi_inf = _tabular(regime, m, pib, steps)
            D_point["infinite"] = infinite[(regime, K)] = _terms(m, pi_inf, opt)
            if K == K1:
                for sweep, fams in (("C", c_family), ("T", t_family)):
                    for fam in fams:
                        pi_f = _tabular(regime, fam["model"], fam["pi_b"], steps)
                        fam["infinite"] = _terms(fam["model"], pi_f, fam["optimum"])
                    knob_infinite[sweep][regime] = [fam["infinite"] for fam in fams]
            deep, run = _deep_policies(regime, m, blocks, prof, agent_models)
            seconds[f"deep {regime} K={K}"] = run.pop("seconds")
            skip = ("agent_converged", "safe_policies")
            runs[f"{regime} K={K}"] = {k: v for k, v in run.items() if k not in skip}
            t0 = time.perf_counter()
            for g, ((sweep, s, n, pt), emp) in enumerate(zip(points, emps, strict=True)):
                mg, o, inf_g = pt["model"], pt["optimum"], pt["infinite"]
                M = emp.to_cmdp(gamma=mg.gamma, kappa=pt["full"].kappa.copy())
                M = M.reorder_costs(list(range(K)))
                tab = _terms(mg, _tabular(regime, M, emp.pi_b_hat, steps), o)
                dp = _terms(mg, deep[g], o)
                row = dict(regime=regime, K=K, sweep=sweep, seed=s, N=n, C=o["C_opt"],
                           T=1.0 / (1.0 - mg.gamma), unseen_pairs=int(emp.unseen.sum()),
                           steps=run["steps"],
                           converged=bool(run["agent_converged"][g]))  # fmt: skip
                for who, t in (("deep", dp), ("tab", tab), ("inf", inf_g)):
                    row.update({f"{who}_{k}": v for k, v in t.items()})
                if run["safe_policies"] is not None:  # Theorem 1's policy, pi_safe
                    ts = _terms(mg, run["safe_policies"][g], o)
                    row["deep_safe_violation"] = ts["violation"]
                    row["deep_safe_excess"] = ts["excess"]
                # the exact decomposition of each linear term (module docstring)
                lin = lambda t: [t["subopt"], *t["excess"]]  # noqa: E731
                row["bias"] = lin(inf_g)
                row["estimation"] = [a - b for a, b in zip(lin(tab), lin(inf_g), strict=True)]
                row["approximation"] = [a - b for a, b in zip(lin(dp), lin(tab), strict=True)]
                row["deep_vs_tab"] = max(
                    abs(dp["J_r"] - tab["J_r"]),
                    max(abs(a - b) for a, b in zip(dp["J_c"], tab["J_c"], strict=True)),
                )
                row["deep_vs_tab_over_scale"] = (
                    row["deep_vs_tab"] * (1.0 - mg.gamma) / max(base.r_max, base.c_max)
                )
                row["gate"] = bool(row["deep_vs_tab_over_scale"] <= prof["regression_tol"])
                row["usable"] = row["converged"] and row["gate"]
                rows.append(row)
            seconds[f"tabular {regime} K={K}"] = time.perf_counter() - t0
    scale = max(base.r_max, base.c_max) / (1 - base.gamma)
    gate = {}
    for regime in regimes:
        for K in models:
            rs = [r for r in rows if r["regime"] == regime and r["K"] == K]
            worst = max(rs, key=lambda r: r["deep_vs_tab_over_scale"])
            gate[f"{regime} K={K}"] = dict(
                max_over_scale=float(worst["deep_vs_tab_over_scale"]),
                tol=prof["regression_tol"],
                rows=len(rs),
                within=sum(r["gate"] for r in rs),
                converged=sum(r["converged"] for r in rs),
                usable=sum(r["usable"] for r in rs),
                passed=all(r["usable"] for r in rs),
            )
    return dict(
        profile=profile,
        rows=rows,
        N=N,
        seeds=seeds,
        K=list(models),
        kappa=base.kappa.tolist(),
        optimum={str(k): v for k, v in optimum.items()},
        infinite={f"{r} K={k}": v for (r, k), v in infinite.items()},
        C_sweep=dict(
            K=K1,
            N=int(prof["C_N"]) if c_family else None,
            C_target=[f["C_target"] for f in c_family],
            C=[f["optimum"]["C_opt"] for f in c_family],
            optimum=[f["optimum"] for f in c_family],
            infinite=knob_infinite["C"],
        ),
        T_sweep=dict(
            K=K1,
            N=int(prof["T_N"]) if t_family else None,
            C_target=float(prof["T_C"]) if t_family else None,
            T=[f["T"] for f in t_family],
            C=[f["optimum"]["C_opt"] for f in t_family],
            kappa=[f["model"].kappa.tolist() for f in t_family],
            optimum=[f["optimum"] for f in t_family],
            infinite=knob_infinite["T"],
        ),
        regression=gate,
        runs=runs,
        stop=dict(STOP),
        value_scale=scale,
        S=S,
        A=A,
        gamma=base.gamma,
        seconds=dict(seconds, total=time.perf_counter() - t_start),
    )


# ----------------------------------------------------------------------------- verdicts
def _array(sw: dict[str, Any], regime: str, K: int, fn) -> np.ndarray:
    """``fn(row)`` as ``(seeds, n_N)`` for one regime and K."""
    N = sw["N"]
    out = np.full((sw["seeds"], len(N)), np.nan)
    for r in sw["rows"]:
        if r["regime"] == regime and r["K"] == K and r["sweep"] == "D":
            out[r["seed"], N.index(r["N"])] = fn(r)
    return out


def _usable(sw: dict[str, Any], regime: str, select) -> dict[float, bool]:
    """Per point (its knob value) of the rows ``select(row)`` picks: whether every seed's run
    converged by ``STOP`` and is within ``regression_tol`` of the value scale of the exact
    tabular algorithm on the same data (``row["usable"]``)."""
    out: dict[float, bool] = {}
    for x, r in select(sw):
        out[x] = out.get(x, True) and bool(r.get("usable", True))
    return out


def _fit_usable(
    x, Y, usable, claimed, *, name, knob, bound=None, extra=None, fit=None, over="",
):  # fmt: skip
    """``fit_exponent`` (or ``fit(x, Y)``) on the points whose runs are usable
    (:func:`_usable`); the others are left out and named in ``extra["left_out"]``. With fewer
    than ``MIN_POINTS`` usable points the fit is inconclusive: it cannot decide, and keeps
    every point's seed mean (drawn as left out) unless ``over`` names the grid the points lie
    on when it is not the fit's knob (an N(eps) fit read on the |D| grid: no points kept)."""
    from .fitting import Fit, fit_exponent

    x = np.asarray(x, float)
    keep = np.array([usable.get(float(v), True) for v in x])
    left = [float(v) for v in x[~keep]]
    extra = dict(extra or {}, left_out=left, usable_points=int(keep.sum()), points=int(x.size))
    if keep.sum() < MIN_POINTS:  # no fit; every point's seed mean is kept, to be drawn
        nan2 = (float("nan"), float("nan"))
        Ya = np.asarray(Y, float)
        Ya = Ya if Ya.ndim == 2 else Ya.reshape(Ya.shape[0], -1)
        with np.errstate(invalid="ignore"):
            mean = np.nanmean(Ya, axis=0)
            sem = np.nanstd(Ya, axis=0, ddof=1) / np.sqrt(np.isfinite(Ya).sum(axis=0))
        why = (f"{len(left)} of {x.size} points not converged or outside the deep-vs-tabular "
               f"gate (left out: {over or knob} = {', '.join(f'{v:g}' for v in left)}); "
               f"{int(keep.sum())} usable < {MIN_POINTS}")  # fmt: skip
        b_all = [] if bound is None else np.asarray(bound, float).tolist()
        if over:
            return Fit(name, knob, claimed, float("nan"), nan2, "inconclusive", why, [], [], [],
                       extra=extra)  # fmt: skip
        return Fit(name, knob, claimed, float("nan"), nan2, "inconclusive", why, x.tolist(),
                   mean.tolist(), sem.tolist(), bound=b_all, n_seeds=Ya.shape[0],
                   extra=extra)  # fmt: skip
    b = None if bound is None else np.asarray(bound, float)[keep]
    if fit is not None:
        return fit(x[keep], np.asarray(Y)[:, keep], extra)
    return fit_exponent(x[keep], np.asarray(Y)[:, keep], claimed, name=name, knob=knob,
                        bound=b, extra=extra)  # fmt: skip


def _D_points(regime: str, K: int):
    return lambda sw: [(float(r["N"]), r) for r in sw["rows"]
                       if r["regime"] == regime and r["K"] == K and r["sweep"] == "D"]  # fmt: skip


def _bound(sw: dict[str, Any], K: int) -> np.ndarray:
    """The bound with constant 1, ``sqrt(C) T^2 sqrt(S A / |D|)`` (the tabular class's
    pseudo-dimension ``S A`` for ``d_theta L log d_theta``; ``r_max = c_max = 1``)."""
    C = sw["optimum"][str(K)]["C_opt"]
    T = 1.0 / (1.0 - sw["gamma"])
    return np.sqrt(C) * T**2 * np.sqrt(sw["S"] * sw["A"] / np.asarray(sw["N"], float))


_LEARNER = {"deep": "deep LexiSafe", "tab": "tabular LexiSafe, same data"}

_QUANTITY = {
    "violation": lambda r, who="deep": r[f"{who}_violation"],
    # Theorem 1's pi_safe (the policy when the safety phases end) where the schedule has
    # one (sequential), else the final policy (interleaved: no end of a safety phase)
    "safe_violation": lambda r, who="deep": r.get(f"{who}_safe_violation", r[f"{who}_violation"]),
    "suboptimality": lambda r, who="deep": max(0.0, r[f"{who}_subopt"]),
    "max": lambda r, who="deep": max(r[f"{who}_violation"], max(0.0, r[f"{who}_subopt"])),
}


def _fit_D(sw, regime, K, q, who="deep"):

    Y = _array(sw, regime, K, lambda r: _QUANTITY[q](r, who))
    label = _LEARNER[who]
    return _fit_usable(
        sw["N"],
        Y,
        _usable(sw, regime, _D_points(regime, K)) if who == "deep" else {},
        -0.5,
        name=f"{regime} regime, K={K}: {q} of {label} vs |D| (exact, true CMDP)",
        knob="|D|",
        bound=_bound(sw, K),
        extra=dict(regime=regime, quantity=f"{q} ({label})", K=K),
    )


def _knob_rows(sw: dict[str, Any], regime: str, knob: str) -> list[tuple[int, dict]]:
    """The ``regime``'s rows of the ``knob`` (``"C"`` or ``"T"``) sweep, each with the index
    of its point in ``sw[f"{knob}_sweep"][knob]`` (the nearest value: a row's T is
    ``1/(1-gamma)`` of its model, recomputed)."""
    x = np.asarray(sw[f"{knob}_sweep"][knob], float)
    return [(int(np.argmin(np.abs(x - r[knob]))), r) for r in sw["rows"]
            if r["regime"] == regime and r["sweep"] == knob]  # fmt: skip


def _fit_knob(sw, regime, q, knob, who="deep"):
    """``q`` at the sweep's fixed ``|D|`` against ``C`` (the exact concentrability of the
    comparator, ``_c_family``; claimed ``+1/2``) or ``T = 1/(1-gamma)`` (``_t_family``, C held;
    claimed ``+2``): the bound grows like ``sqrt(C) T^2``."""

    info = sw[f"{knob}_sweep"]
    x = np.asarray(info[knob], float)
    Y = np.full((sw["seeds"], x.size), np.nan)
    for i, r in _knob_rows(sw, regime, knob):
        Y[r["seed"], i] = _QUANTITY[q](r, who)
    order = np.argsort(x)
    C = x if knob == "C" else np.asarray(info["C"], float)
    T = 1.0 / (1.0 - sw["gamma"]) if knob == "C" else x
    bound = (np.sqrt(C) * T**2 * np.sqrt(sw["S"] * sw["A"] / info["N"]))[order]
    label = _LEARNER[who]
    held = "" if knob == "C" else f", C={info['C_target']:g}"
    rows = _knob_rows(sw, regime, knob)
    usable = (
        _usable(sw, regime, lambda _sw: [(float(x[i]), r) for i, r in rows])
        if who == "deep"
        else {}
    )
    return _fit_usable(
        x[order],
        Y[:, order],
        usable,
        0.5 if knob == "C" else 2.0,
        name=f"{regime} regime, K={info['K']}: {q} of {label} vs {knob} at |D|={info['N']}"
        f"{held} (exact, true CMDP)",
        knob=knob,
        bound=bound,
        extra=dict(
            regime=regime, quantity=f"{q} ({label})", K=info["K"], fixed={"|D|": info["N"]}
        ),  # fmt: skip
    )


def _eps_fit(sw, regime, K, q="max"):
    """N(eps) of ``q`` against 1/eps (``fitting.fit_n_eps``, the eps grid rule of ``measures``)."""
    from .fitting import fit_n_eps

    Y = _array(sw, regime, K, lambda r: _QUANTITY[q](r))
    name = f"{regime} regime, K={K}: N(eps) of {q}(violation, suboptimality) vs 1/eps"
    return _fit_usable(
        sw["N"], Y, _usable(sw, regime, _D_points(regime, K)), 2.0, name=name, knob="1/eps",
        extra=dict(regime=regime, K=K), over="|D|",
        fit=lambda x, Yk, extra: fit_n_eps(x, Yk, lambda Yb: Yb.mean(axis=0), name=name,
                                           extra=extra),
    )  # fmt: skip


def _k_fit(sw, regime):
    """N(eps) of max(violation, suboptimality) against K at one common eps (``measures``'
    rule: the geometric mean of the range reachable at every K)."""
    from .fitting import Fit, _eps_grid, fit_statistic, n_for_eps, sample_complexity_half_width

    N = np.asarray(sw["N"], float)
    Ks = sw["K"]
    Y = np.stack([_array(sw, regime, K, lambda r: _QUANTITY["max"](r)) for K in Ks], axis=1)
    name = f"{regime} regime: N(eps) of max(violation, suboptimality) vs K"
    ok = [_usable(sw, regime, _D_points(regime, K)) for K in Ks]
    keep = np.array([all(u.get(float(n), True) for u in ok) for n in N])
    if keep.sum() < MIN_POINTS:  # the |D| grid each N(eps) is read on
        return _fit_usable(N, Y[:, 0], dict(zip(map(float, N), keep, strict=True)), 1.0,
                           name=name, knob="K", extra=dict(regime=regime),
                           over="|D|")  # fmt: skip
    N, Y = N[keep], Y[..., keep]
    eps = _eps_grid(Y.mean(axis=0))
    if eps is None:
        nan2 = (float("nan"), float("nan"))
        return Fit(name, "K", 1.0, float("nan"), nan2, "inconclusive",
                   "no eps reachable at every K on the |D| grid", list(map(float, Ks)), [], [],
                   extra=dict(regime=regime))  # fmt: skip
    e = float(np.sqrt(eps[0] * eps[-1]))
    x = np.asarray(Ks, float)

    def stat(Yb):
        m = Yb.mean(axis=0)
        Ns = np.array([n_for_eps(N, m[j], e) for j in range(m.shape[0])])
        ok = np.isfinite(Ns)
        return x[ok], Ns[ok]

    return fit_statistic(x, Y, stat, 1.0, name=f"{name} (eps={e:.3g})", knob="K",
                         half_width=sample_complexity_half_width("K"),
                         extra=dict(regime=regime, eps=e))  # fmt: skip


def _point_means(rs: list[dict]) -> dict[str, Any]:
    """Seed means over the rows ``rs`` of one point: each linear term's total = bias +
    estimation + approximation (term 0: ``J_r* - J_r``; term j+1: ``J_cj - kappa_j``), the
    violation and the suboptimality."""
    mean = lambda k: np.mean([r[k] for r in rs], axis=0).tolist()  # noqa: E731
    total = np.mean([[r["deep_subopt"], *r["deep_excess"]] for r in rs], axis=0)
    return dict(terms="[J_r* - J_r, J_c_j - kappa_j ...]", total=total.tolist(),
                bias=mean("bias"), estimation=mean("estimation"),
                approximation=mean("approximation"),
                violation=float(np.mean([r["deep_violation"] for r in rs])),
                suboptimality=float(np.mean([r["deep_subopt"] for r in rs])),
                deep_vs_tab_over_scale_per_seed=[r["deep_vs_tab_over_scale"] for r in rs],
                converged=all(r.get("converged", True) for r in rs),
                within_gate=all(r.get("gate", True) for r in rs),
                usable=all(r.get("usable", True) for r in rs))  # fmt: skip


def _decomposition(sw: dict[str, Any], K: int) -> list[dict[str, Any]]:
    """:func:`_point_means` per (regime, |D|) of the |D| sweep at ``K`` costs."""
    out = []
    for regime in REGIMES:
        for n in sw["N"]:
            rs = [r for r in sw["rows"] if r["regime"] == regime and r["K"] == K
                  and r["sweep"] == "D" and r["N"] == n]  # fmt: skip
            if not rs:
                continue
            out.append(dict(regime=regime, K=K, N=n, **_point_means(rs),
                            suboptimality_unrestricted=float(
                                np.mean([r["deep_subopt_unrestricted"] for r in rs]))))  # fmt: skip
    return out


def _decomposition_knob(sw: dict[str, Any], knob: str) -> list[dict[str, Any]]:
    """:func:`_point_means` per (regime, knob value) of the ``C`` or ``T`` sweep, with the
    largest deep-vs-tabular on the same data over the value scale among its seeds and whether
    every seed is within the gate's tolerance."""
    info = sw[f"{knob}_sweep"]
    out = []
    for regime in REGIMES:
        rows = _knob_rows(sw, regime, knob)
        for i in np.argsort(info[knob]):
            rs = [r for j, r in rows if j == i]
            if not rs:
                continue
            pm = _point_means(rs)
            ratio = float(max(pm["deep_vs_tab_over_scale_per_seed"]))
            out.append({"regime": regime, "K": info["K"], "N": info["N"], knob: info[knob][i],
                        **pm, "deep_vs_tab_over_scale": ratio,
                        "approximation_trusted": pm["within_gate"]})  # fmt: skip
    return out


def _knob_trust_text(sw: dict[str, Any], regime: str, knob_rows: dict[str, list]) -> str:
    """The regression gate's reading at the C and T sweeps' points (``knob_rows``: their
    :func:`_decomposition_knob`): where deep minus tabular on the same data exceeds
    ``regression_tol`` of the value scale, that point's approximation term is not trusted."""
    tol = sw["regression"][f"{regime} K={sw['C_sweep']['K']}"]["tol"]
    bad = [f"{knob}={row[knob]:.3g} ({row['deep_vs_tab_over_scale']:.3g})"
           for knob in ("C", "T") for row in knob_rows[knob]
           if row["regime"] == regime and not row["approximation_trusted"]]  # fmt: skip
    if not (sw["C_sweep"]["C"] or sw["T_sweep"]["T"]):
        return ""
    if not bad:
        return f"; C and T sweeps: deep-vs-tabular within {tol:g} of the value scale at every point"
    return (f"; C and T sweeps: deep-vs-tabular above {tol:g} of the value scale (approximation "
            f"term NOT trusted) at {', '.join(bad)}")  # fmt: skip


def _terms_text(sw, regime, K, term) -> str:
    d = [x for x in _decomposition(sw, K) if x["regime"] == regime]
    parts = []
    for x in (d[0], d[-1]):
        parts.append(
            f"|D|={x['N']}: {x['total'][term]:.3g} = bias {x['bias'][term]:.3g} + estimation "
            f"{x['estimation'][term]:.3g} + approximation {x['approximation'][term]:.3g}"
        )
    gate = sw["regression"][f"{regime} K={K}"]
    return (
        "; ".join(parts)
        + f" (deep-vs-tabular on the same data, largest over every point and seed: "
        f"{gate['max_over_scale']:.3g} of the value scale vs tol {gate['tol']:g}; "
        f"{gate['usable']} of {gate['rows']} runs converged and within it)"
    )


def _curve_text() -> str:
    """The paper regime's curve over its iteration count at infinite data, from the committed
    ``experiment iteration_curve`` evidence (its runs take minutes; empty if absent)."""
    import json

    from ..outputs import TRACKED_RESULTS

    path = TRACKED_RESULTS / "experiments" / "iteration_curve.json"
    if not path.exists():
        return ""
    res = json.loads(path.read_text())
    bits = []
    for r in res["runs"]:
        t = r["tabular"]["summary"]
        bits.append(f"K={r['K']}: {t['min_both_over_scale']:.3g} at {t['at_iteration']} "
                    f"iterations (violation {t['violation_at_min']:.3g}, suboptimality "
                    f"{t['subopt_at_min']:.3g})")  # fmt: skip
    t_max = res["size_parameters"]["t_max"]
    return (f". No fixed point: at infinite data (experiment iteration_curve, "
            f"{path.relative_to(TRACKED_RESULTS.parent.parent)}) the exact printed recipe's "
            f"smallest max(violation, suboptimality) over 1..{t_max} iterations, over the value "
            f"scale, is {'; '.join(bits)}: no count brings both to the bound")  # fmt: skip


def _left_out_text(fits: list, runs: dict[str, Any], regime: str) -> str:
    """How many fitted points were left out (not converged by ``STOP`` or outside the gate),
    and the regime's runs: updates used of the budget, converged or not."""
    n = sum(f.extra.get("points", len(f.x)) for f in fits)
    left = sum(len(f.extra.get("left_out", [])) for f in fits)
    rs = [f"{k.split(' ', 1)[1]}: {v['steps']}/{v['budget']} updates, "
          f"{'converged' if v['converged'] else 'NOT converged'}"
          for k, v in runs.items() if k.startswith(regime)]  # fmt: skip
    return (f" [{left} of {n} fitted points left out (not converged or outside the gate); runs "
            f"{'; '.join(rs)}]")  # fmt: skip


_DEEP_IDS = (
    "thm1.statement.deep",
    "thm2.statement.deep",
    "thm3.sample_complexity.deep",
    "cor1.k_scaling.deep",
)


def measure_deep(cid: str, profile: str | None = None) -> dict[str, Any]:
    """One of the four ``.deep`` entries (module docstring), with its evidence written."""
    from lexi_deep.device import platform_fingerprint

    from ..settings import profile_name
    from .fitting import (
        RULE,
        _name,
        _out,
        plot_fits,
        with_multiplicity,
        worst_verdict,
        write_json,
        write_rows,
    )
    from .predictions import prediction

    if cid not in _DEEP_IDS:
        raise KeyError(cid)
    p = profile_name(profile)
    t0 = time.perf_counter()
    sw = deep_sweep(p)
    K1 = min(sw["K"])
    comps: dict[str, list] = {r: [] for r in REGIMES}
    extra = []
    if cid == "thm1.statement.deep":
        q, term = "safe_violation", 1
    elif cid == "thm2.statement.deep":
        q, term = "suboptimality", 0
    else:
        q, term = "max", None
    for regime in REGIMES:
        if cid in ("thm1.statement.deep", "thm2.statement.deep"):
            q_tab = "violation" if q == "safe_violation" else q  # the tabular final policy
            comps[regime].append(_fit_D(sw, regime, K1, q))
            extra.append(_fit_D(sw, regime, K1, q_tab, who="tab"))
            for knob in ("C", "T"):
                if sw[f"{knob}_sweep"][knob]:
                    comps[regime].append(_fit_knob(sw, regime, q, knob))
                    extra.append(_fit_knob(sw, regime, q_tab, knob, who="tab"))
        elif cid == "thm3.sample_complexity.deep":
            comps[regime] += [_eps_fit(sw, regime, K1), _fit_D(sw, regime, K1, "max")]
        else:
            comps[regime].append(_k_fit(sw, regime))
            comps[regime] += [_fit_D(sw, regime, K, "max") for K in sw["K"][1:]]
    for regime in REGIMES:
        comps[regime] = with_multiplicity(comps[regime])
    knob_rows = {knob: _decomposition_knob(sw, knob) for knob in ("C", "T")}
    verdicts = {r: worst_verdict([f.verdict for f in comps[r]]) for r in REGIMES}
    parts = []
    for regime in REGIMES:
        order = {"inconsistent": 0, "inconclusive": 1, "consistent": 2}
        bad = sorted([f for f in comps[regime] if f.verdict != "consistent"] or comps[regime],
                     key=lambda f: order[f.verdict])  # fmt: skip
        line = f"{regime} regime -> {verdicts[regime]}: " + "; ".join(f.figure() for f in bad[:2])
        line += _left_out_text(comps[regime], sw["runs"], regime)
        if regime == "paper":
            line += _curve_text()
        t = term if term is not None else 0
        line += f". Terms of {'J_r* - J_r' if t == 0 else 'J_c - kappa'} (K={K1}): "
        line += _terms_text(sw, regime, K1, t)
        if cid in ("thm1.statement.deep", "thm2.statement.deep"):
            line += _knob_trust_text(sw, regime, knob_rows)
        parts.append(line)
    what = {
        "thm1.statement.deep": "violation max_j (J_cj - kappa_j)^+ of pi_safe, the policy when "
        "the safety phases end (corrected regime; the paper regime's interleaved schedule has "
        "no such point, so its final policy)",
        "thm2.statement.deep": "suboptimality J_r(pi*) - J_r (Support(pi_b) optimum) of the "
        "trained policy",
        "thm3.sample_complexity.deep": "N(eps) of max(violation, suboptimality) of the trained "
        "policy",
        "cor1.k_scaling.deep": "N(eps) of max(violation, suboptimality) of the trained policy "
        "against K",
    }[cid]
    figure = (
        f"deep LexiSafe (lexi_deep.train, one-hot, {sw['seeds']} seeds x ({len(sw['N'])} |D| + "
        f"{len(sw['C_sweep']['C'])} C + {len(sw['T_sweep']['T'])} T points) batched as agents), "
        f"{what}, against the exact optimum, evaluated exactly on the true CMDP. "
        + " || ".join(parts)
    )
    stem = f"{p}/{cid.replace('.', '_')}"
    all_f = comps["paper"] + comps["corrected"] + extra
    roles = (["paper_total"] * len(comps["paper"]) + ["corrected_total"] * len(comps["corrected"])
             + ["supplementary"] * len(extra))  # fmt: skip
    plot = plot_fits(_out(f"{stem}.png"), all_f, f"{cid} ({p}): paper regime {verdicts['paper']}, "
                     f"corrected regime {verdicts['corrected']}", roles=roles, cols=3)  # fmt: skip
    flat = [{k: (v if not isinstance(v, list) else " ".join(f"{x:.6g}" for x in v))
             for k, v in r.items()} for r in sw["rows"]]  # fmt: skip
    csv = write_rows(_out(f"{p}/deep_runs.csv"), flat)
    res = dict(
        id=cid,
        verdict=verdicts["paper"],
        corrected_verdict=verdicts["corrected"],
        regime="deep LexiSafe, paper regime (the entry's verdict) and corrected regime",
        figure=figure,
        components=[dict(role=r, **f.as_dict()) for r, f in zip(roles, all_f, strict=True)],
        decomposition={str(K): _decomposition(sw, K) for K in sw["K"]},
        decomposition_C=knob_rows["C"],
        decomposition_T=knob_rows["T"],
        C_sweep={k: v for k, v in sw["C_sweep"].items() if k != "infinite"},
        T_sweep={k: v for k, v in sw["T_sweep"].items() if k != "infinite"},
        regression=sw["regression"],
        runs=sw["runs"],
        stop=sw["stop"],
        optimum=sw["optimum"],
        infinite_data=sw["infinite"],
        kappa=sw["kappa"],
        rule=RULE,
        prediction=prediction(cid, p),
        profile=p,
        seconds=time.perf_counter() - t0,
        sweep_seconds=sw["seconds"],
        platform=platform_fingerprint(),
    )
    ev = _out(f"{stem}.json")
    res.update(
        evidence=_name(f"{stem}.json"),
        plot=_name(f"{stem}.png"),
        csv=_name(f"{p}/deep_runs.csv"),
        written=dict(evidence=str(ev), plot=str(plot), csv=str(csv)),
    )
    write_json(ev, {k: v for k, v in res.items() if k != "sweep_seconds"})
    return res
