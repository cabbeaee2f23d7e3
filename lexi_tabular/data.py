"""Behaviour policies, offline datasets, empirical models and file formats (DESIGN.md,
"Offline datasets").

A dataset is one transition per row in the DSRL layout (``observations``, ``actions``,
``rewards``, ``costs``, ``next_observations``, ``terminals``, ``timeouts``) plus the tabular
extras ``states`` / ``next_states`` (int64) and metadata. ``observations`` is the integer
state written as a float64 column ``(N, 1)`` (exact for any ``S < 2**53``); a one-hot
encoding would be ``(N, S)`` and is left to the consumer (``OfflineDataset.one_hot``).

Two sampling modes (``sample_dataset``):

* ``"iid"``: ``(s, a) ~ d^{pi_b}`` (the normalised discounted occupancy, computed exactly),
  ``s' ~ P(.|s, a)``: the sampling model the theory assumes. Each row is its own fragment;
  ``initial_states`` holds ``n0`` extra draws from ``d0`` so that the empirical model has a
  ``d0`` estimate.
* ``"trajectories"``: episodes rolled from ``d0`` under ``pi_b``, many in parallel. With
  ``horizon="geometric"`` (default) each episode's length is Geometric(1 - gamma), so the
  pooled empirical state-action frequency is a ratio estimator of ``d^{pi_b}`` (the
  expected number of visits to ``(s, a)`` in one episode is ``d^{pi_b}(s, a) / (1-gamma)``
  and the expected length ``1/(1-gamma)``); with an integer horizon ``H`` every episode is
  cut at ``H`` steps (``timeouts``) and the pooled frequency is the undiscounted average over
  the first ``H`` steps instead. An episode also ends when it enters a terminal state
  (``cmdp.terminal``; ``terminals = True``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import scipy.optimize as sopt
import scipy.sparse as sp

from .cmdp import TabularCMDP
from .errors import InvalidDatasetError
from .evaluation import check_policy, concentrability, occupancy, value_iteration
from .generators import SPARSE_ABOVE, as_rng

__all__ = [
    "uniform_behaviour",
    "epsilon_mixture",
    "mixture",
    "safe_unsafe_behaviour",
    "behaviour_with_concentrability",
    "sample_dataset",
    "OfflineDataset",
    "EmpiricalModel",
    "concatenate",
    "REQUIRED_KEYS",
]

#: The DSRL layout: one transition per row (DESIGN.md, "Offline datasets").
DSRL_KEYS = (
    "observations",
    "actions",
    "rewards",
    "costs",
    "next_observations",
    "terminals",
    "timeouts",
)
#: Keys every tabular dataset holds (the DSRL layout plus the integer states).
REQUIRED_KEYS = DSRL_KEYS + ("states", "next_states")
_OPTIONAL_ARRAYS = ("initial_states", "behaviour_policy")


# ----------------------------------------------------------------------- behaviour policies
def uniform_behaviour(cmdp: TabularCMDP) -> np.ndarray:
    """The uniform behaviour policy ``(S, A)``."""
    return np.full((cmdp.S, cmdp.A), 1.0 / cmdp.A)


def mixture(pi_1: np.ndarray, pi_2: np.ndarray, w: float) -> np.ndarray:
    """``(1 - w) pi_1 + w pi_2`` for ``w`` in ``[0, 1]`` (a per-state mixture of action laws)."""
    if not 0.0 <= w <= 1.0:
        raise ValueError(f"w = {w}: must lie in [0, 1]")
    pi_1 = np.asarray(pi_1, dtype=np.float64)
    pi_2 = np.asarray(pi_2, dtype=np.float64)
    if pi_1.shape != pi_2.shape:
        raise ValueError(f"pi_1 {pi_1.shape} and pi_2 {pi_2.shape}: shapes differ")
    return (1.0 - w) * pi_1 + w * pi_2


def epsilon_mixture(pi: np.ndarray, eps: float) -> np.ndarray:
    """``(1 - eps) pi + eps * uniform``: full action support for any ``eps > 0``."""
    pi = np.asarray(pi, dtype=np.float64)
    return mixture(pi, np.full_like(pi, 1.0 / pi.shape[1]), eps)


def safe_unsafe_behaviour(
    cmdp: TabularCMDP, w_unsafe: float, *, cost_index: int = 0, eps: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A mixture of a safe and an unsafe policy: ``(pi_b, pi_safe, pi_unsafe)``.

    ``pi_safe`` minimises ``J_c`` of cost ``cost_index`` (value iteration on that cost);
    ``pi_unsafe`` maximises ``J_r`` ignoring every cost. Both are deterministic;
    ``pi_b = epsilon_mixture(mixture(pi_safe, pi_unsafe, w_unsafe), eps)``.
    """
    if not 0 <= cost_index < cmdp.K:
        raise ValueError(f"cost_index = {cost_index}: the model has K = {cmdp.K} costs")
    _, pi_safe = value_iteration(cmdp, cost_index, maximize=False)
    _, pi_unsafe = value_iteration(cmdp, None, maximize=True)
    return epsilon_mixture(mixture(pi_safe, pi_unsafe, w_unsafe), eps), pi_safe, pi_unsafe


def _anti_policy(target: np.ndarray) -> np.ndarray:
    """Uniform over ``argmin_a target(a|s)`` in each state (the actions target likes least)."""
    low = target <= target.min(axis=1, keepdims=True) + 1e-15
    return low / low.sum(axis=1, keepdims=True)


def behaviour_with_concentrability(
    cmdp: TabularCMDP,
    target_pi: np.ndarray,
    C: float,
    *,
    other: np.ndarray | None = None,
    rtol: float = 1e-6,
) -> tuple[np.ndarray, float]:
    """A behaviour policy ``pi_b`` with ``concentrability(cmdp, target_pi, pi_b) = C``.

    Construction: ``pi_b(w) = (1 - w) target_pi + w other`` with ``other`` uniform over
    ``argmin_a target_pi(a|s)`` in each state (default), and ``w`` found by Brent's method on
    ``log C(w) - log C`` in the variable ``u = -log(1 - w)`` (``C(w)`` grows like
    ``1/(1-w)``), where ``C(w)`` is computed exactly by ``evaluation.concentrability``
    (assumption_1, the max ratio). ``C(0) = 1``; for ``w < 1`` the support of
    ``d^{pi_b}`` contains that of ``d^{target}``, so ``C(w)`` is finite and continuous, and
    it tends to infinity as ``w -> 1`` whenever ``target_pi`` is not uniform at some state
    it reaches (then ``other`` gives zero probability to an action ``target_pi`` uses).

    Limits: ``C < 1`` is impossible (both occupancies sum to 1); if ``target_pi`` is uniform
    at every state it reaches, only ``C`` up to ``C(w -> 1)`` is reachable and a larger
    request raises ``ValueError`` naming the largest value; ``C(w)`` need not be monotone,
    so the ``w`` returned is a root, not necessarily the only one.

    Returns:
        ``(pi_b, w)``.
    """
    target = check_policy(cmdp, target_pi, "target_pi")
    C = float(C)
    if not (C >= 1.0 and np.isfinite(C)):
        raise ValueError(f"C = {C}: concentrability is >= 1 and finite")
    other = _anti_policy(target) if other is None else check_policy(cmdp, other, "other")
    if C == 1.0:
        return target.copy(), 0.0

    def pi_of(u: float) -> np.ndarray:
        w = -math.expm1(-u)
        return mixture(target, other, w)

    def g(u: float) -> float:
        return math.log(concentrability(cmdp, target, pi_of(u))) - math.log(C)

    u_hi = max(1.0, math.log(C))
    while g(u_hi) < 0.0:
        if u_hi > 36.0:
            best = concentrability(cmdp, target, pi_of(u_hi))
            raise ValueError(
                f"C = {C}: this construction reaches at most about {best:.6g} for this target "
                "(target_pi is uniform, or nearly so, where it goes); pass another `other`"
            )
        u_hi *= 2.0
    u = sopt.brentq(g, 0.0, u_hi, xtol=1e-14, rtol=1e-14, maxiter=200)
    pi_b = pi_of(u)
    got = concentrability(cmdp, target, pi_b)
    if abs(got / C - 1.0) > rtol:
        raise ValueError(f"C = {C}: root finding stopped at C = {got} (rtol {rtol})")
    return pi_b, float(-math.expm1(-u))


# ----------------------------------------------------------------------- fast row sampling
class _RowSampler:
    """Draws one column per requested row of a row-stochastic (CSR) matrix.

    Keys ``row + (cumulative sum within the row)`` increase globally, so one
    ``searchsorted`` on ``row + u`` (``u ~ U[0, 1)``) samples every row at once.
    """

    def __init__(self, M: Any):
        M = sp.csr_matrix(M, dtype=np.float64, copy=True)
        M.eliminate_zeros()
        self.indices = M.indices
        n_rows = M.shape[0]
        counts = np.diff(M.indptr)
        if (counts == 0).any():
            raise ValueError(f"row {int(np.argmax(counts == 0))} has no positive entry")
        row_of = np.repeat(np.arange(n_rows), counts)
        data = M.data
        csum = np.cumsum(data)
        start = np.concatenate([[0.0], csum])[M.indptr[:-1]]
        local = csum - np.repeat(start, counts)
        totals = local[M.indptr[1:] - 1]
        local = local / np.repeat(totals, counts)
        local[M.indptr[1:] - 1] = 1.0
        self.keys = row_of + local
        self.lo = M.indptr[:-1]
        self.hi = M.indptr[1:] - 1

    def sample(self, rows: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        u = rng.random(rows.shape[0])
        k = np.searchsorted(self.keys, rows + u, side="right")
        k = np.clip(k, self.lo[rows], self.hi[rows])
        return self.indices[k]


def _transition_sampler(cmdp: TabularCMDP) -> _RowSampler:
    return _RowSampler(cmdp.P if cmdp.is_sparse else cmdp.P_flat)


# ----------------------------------------------------------------------- sampling datasets
def _rng_and_seed(rng: Any) -> tuple[np.random.Generator, Any, Any]:
    seed = int(rng) if isinstance(rng, (int, np.integer)) else None
    g = as_rng(rng)
    return g, seed, g.bit_generator.state


def sample_dataset(
    cmdp: TabularCMDP,
    pi_b: np.ndarray,
    n: int,
    *,
    mode: str = "trajectories",
    horizon: int | str = "geometric",
    rng: Any,
    n_envs: int | None = None,
    n_initial: int | None = None,
) -> OfflineDataset:
    """Draw ``n`` transitions from ``cmdp`` under the behaviour policy ``pi_b``.

    Args:
        cmdp: the true model.  pi_b: behaviour policy ``(S, A)``.  n: number of transitions.
        mode: ``"trajectories"`` (episodes from ``d0``) or ``"iid"`` (``(s,a) ~ d^{pi_b}``,
            ``s' ~ P``); see the module docstring.
        horizon: trajectories only: ``"geometric"`` (length ~ Geometric(1 - gamma)) or an
            integer episode length ``H`` (truncation marked in ``timeouts``).
        rng: generator or seed (recorded in the metadata, with the generator's state).
        n_envs: episodes rolled in parallel (default ``clip(n // 64, 1, 16384)``). Each
            parallel stream is written out contiguously, episodes in order, so the dataset
            is a sequence of whole episodes except where a stream is cut at its end.
        n_initial: iid only: extra draws from ``d0`` kept as ``initial_states``
            (default ``max(1, round(n (1 - gamma)))``, the expected number of episode starts
            in ``n`` transitions of geometric-length trajectories).

    Vectorised: 10^6 transitions take about a second at ``S = 1000``.
    """
    pi_b = check_policy(cmdp, pi_b, "pi_b")
    n = int(n)
    if n < 1:
        raise ValueError(f"n = {n}: need at least one transition")
    if mode not in ("trajectories", "iid"):
        raise ValueError(f"mode = {mode!r}: expected 'trajectories' or 'iid'")
    g, seed, state = _rng_and_seed(rng)
    S, A = cmdp.S, cmdp.A
    P_sampler = _transition_sampler(cmdp)
    pi_sampler = _RowSampler(pi_b)
    terminal = cmdp.terminal if cmdp.terminal is not None else np.zeros(S, dtype=bool)
    meta: dict[str, Any] = {
        "mode": mode,
        "seed": seed,
        "rng_state": _jsonable(state),
        "generator": _jsonable(dict(cmdp.info)),
        "gamma": cmdp.gamma,
    }
    initial_states = None
    if mode == "iid":
        d = occupancy(cmdp, pi_b).reshape(-1)
        d = np.clip(d, 0.0, None)
        sa = _RowSampler(d[None] / d.sum()).sample(np.zeros(n, dtype=np.int64), g)
        s, a = sa // A, sa % A
        s2 = P_sampler.sample(sa, g)
        terminals = terminal[s2]
        timeouts = np.zeros(n, dtype=bool)
        timeouts[-1] = not terminals[-1]
        if n_initial is None:
            n_initial = max(1, int(round(n * (1.0 - cmdp.gamma))))
        d0_sampler = _RowSampler(cmdp.d0[None])
        initial_states = d0_sampler.sample(np.zeros(int(n_initial), dtype=np.int64), g)
        meta["n_initial"] = int(n_initial)
    else:
        geometric = isinstance(horizon, str)
        if geometric and horizon != "geometric":
            raise ValueError(f"horizon = {horizon!r}: expected 'geometric' or an integer")
        if not geometric and int(horizon) < 1:
            raise ValueError(f"horizon = {horizon}: must be >= 1")
        meta["horizon"] = horizon if geometric else int(horizon)
        E = int(np.clip(n // 64, 1, 16384)) if n_envs is None else int(n_envs)
        T = -(-n // E)
        d0_sampler = _RowSampler(cmdp.d0[None])
        zeros = np.zeros(E, dtype=np.int64)

        def new_lengths(k: int) -> np.ndarray:
            if geometric:
                return g.geometric(1.0 - cmdp.gamma, size=k)
            return np.full(k, int(horizon))

        cur = d0_sampler.sample(zeros, g)
        left = new_lengths(E)
        s = np.empty((T, E), dtype=np.int64)
        a = np.empty((T, E), dtype=np.int64)
        s2 = np.empty((T, E), dtype=np.int64)
        term = np.empty((T, E), dtype=bool)
        tout = np.empty((T, E), dtype=bool)
        for t in range(T):
            act = pi_sampler.sample(cur, g)
            nxt = P_sampler.sample(cur * A + act, g)
            left -= 1
            is_term = terminal[nxt]
            is_tout = (left <= 0) & ~is_term
            s[t], a[t], s2[t], term[t], tout[t] = cur, act, nxt, is_term, is_tout
            done = is_term | is_tout
            cur = nxt
            k = int(done.sum())
            if k:
                cur[done] = d0_sampler.sample(zeros[:k], g)
                left[done] = new_lengths(k)
        tout[-1] |= ~term[-1]  # each stream is cut after its last step
        s, a, s2, terminals, timeouts = (x.T.reshape(-1)[:n] for x in (s, a, s2, term, tout))
        timeouts = timeouts.copy()
        timeouts[-1] = not terminals[-1]
        meta["n_envs"] = E
    rewards = cmdp.r[s, a]
    costs = cmdp.c[:, s, a].T  # (N, K)
    if cmdp.K == 1:
        costs = costs[:, 0]
    return OfflineDataset(
        observations=s.astype(np.float64)[:, None],
        actions=a.astype(np.int64),
        rewards=rewards,
        costs=costs,
        next_observations=s2.astype(np.float64)[:, None],
        terminals=terminals.astype(bool),
        timeouts=timeouts.astype(bool),
        states=s.astype(np.int64),
        next_states=s2.astype(np.int64),
        n_states=S,
        n_actions=A,
        n_costs=cmdp.K,
        behaviour_policy=pi_b.copy(),
        initial_states=initial_states,
        metadata=meta,
    )


def _jsonable(x: Any) -> Any:
    """``x`` with numpy scalars and arrays turned into JSON-compatible Python values."""
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return repr(x)
    return x


# ----------------------------------------------------------------------- the dataset
def _fail(key: str, problem: str) -> InvalidDatasetError:
    return InvalidDatasetError(f"{key}: {problem}")


@dataclass(frozen=True, eq=False, repr=False)
class OfflineDataset:
    """Offline transitions in the DSRL layout with tabular extras (DESIGN.md).

    Attributes:
        observations, next_observations: ``(N, 1)`` float64, the state index as a feature.
        actions: ``(N,)`` int64 in ``[0, A)``.  rewards: ``(N,)`` float64.
        costs: ``(N,)`` for ``K = 1``, ``(N, K)`` otherwise (``(N, 0)`` for ``K = 0``).
        terminals, timeouts: ``(N,)`` bool (episode ended in a terminal state / was cut).
        states, next_states: ``(N,)`` int64 in ``[0, S)``.
        n_states, n_actions, n_costs: ``S``, ``A``, ``K``.
        behaviour_policy: the ``(S, A)`` policy that generated the data, if known.
        initial_states: optional int64 draws from ``d0`` (iid mode).
        metadata: JSON-serialisable dict (mode, seed, rng state, generator info, ...).

    Validation raises ``InvalidDatasetError`` naming the key and the problem.
    """

    observations: Any
    actions: Any
    rewards: Any
    costs: Any
    next_observations: Any
    terminals: Any
    timeouts: Any
    states: Any
    next_states: Any
    n_states: int
    n_actions: int
    n_costs: int
    behaviour_policy: Any = None
    initial_states: Any = None
    metadata: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        S, A, K = int(self.n_states), int(self.n_actions), int(self.n_costs)
        if S < 1 or A < 1 or K < 0:
            raise _fail("n_states/n_actions/n_costs", f"need S, A >= 1, K >= 0; got {S, A, K}")
        set_(self, "n_states", S)
        set_(self, "n_actions", A)
        set_(self, "n_costs", K)
        N = None
        for key in REQUIRED_KEYS:
            val = getattr(self, key)
            if val is None:
                raise _fail(key, "missing")
            arr = np.array(val, copy=True)
            if arr.ndim == 0:
                raise _fail(key, "expected an array with one row per transition, got a scalar")
            if N is None:
                N = arr.shape[0]
            elif arr.shape[0] != N:
                raise _fail(key, f"length {arr.shape[0]} differs from observations' {N}")
            set_(self, key, arr)
        if N == 0:
            raise _fail("observations", "the dataset is empty")
        for key in ("observations", "next_observations", "rewards", "costs"):
            arr = getattr(self, key)
            if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
                raise _fail(key, f"expected numbers, got dtype {arr.dtype}")
            arr = arr.astype(np.float64, copy=False)
            bad = ~np.isfinite(arr)
            if bad.any():
                i = int(np.argwhere(bad)[0][0])
                raise _fail(key, f"row {i} is not finite (NaN or inf)")
            set_(self, key, arr)
        for key in ("observations", "next_observations"):
            if getattr(self, key).ndim != 2:
                raise _fail(key, f"expected shape (N, obs_dim), got {getattr(self, key).shape}")
        for key, bound in (("actions", A), ("states", S), ("next_states", S)):
            arr = getattr(self, key)
            if arr.ndim != 1:
                raise _fail(key, f"expected shape (N,), got {arr.shape}")
            if not np.issubdtype(arr.dtype, np.integer):
                if (
                    np.issubdtype(arr.dtype, np.floating)
                    and np.all(np.isfinite(arr))
                    and np.all(arr == np.round(arr))
                ):
                    arr = arr.astype(np.int64)
                else:
                    raise _fail(key, f"expected integers, got dtype {arr.dtype}")
            arr = arr.astype(np.int64, copy=False)
            out = (arr < 0) | (arr >= bound)
            if out.any():
                i = int(np.argmax(out))
                raise _fail(key, f"row {i} = {arr[i]} out of range [0, {bound})")
            set_(self, key, arr)
        for key in ("terminals", "timeouts"):
            arr = getattr(self, key)
            if arr.ndim != 1:
                raise _fail(key, f"expected shape (N,), got {arr.shape}")
            if arr.dtype != bool:
                if not np.isin(arr, (0, 1)).all():
                    raise _fail(key, "expected booleans (0/1)")
                arr = arr.astype(bool)
            set_(self, key, arr)
        for key in ("rewards",):
            if getattr(self, key).ndim != 1:
                raise _fail(key, f"expected shape (N,), got {getattr(self, key).shape}")
        costs = self.costs
        want = (N,) if K == 1 else (N, K)
        if costs.shape != want:
            raise _fail("costs", f"expected shape {want} for K = {K} costs, got {costs.shape}")
        if (self.observations[:, 0] != self.states).any():
            i = int(np.argmax(self.observations[:, 0] != self.states))
            raise _fail("observations", f"row {i} does not match states[{i}]")
        if (self.next_observations[:, 0] != self.next_states).any():
            i = int(np.argmax(self.next_observations[:, 0] != self.next_states))
            raise _fail("next_observations", f"row {i} does not match next_states[{i}]")
        if self.behaviour_policy is not None:
            pb = np.array(self.behaviour_policy, dtype=np.float64, copy=True)
            if pb.shape != (S, A):
                raise _fail("behaviour_policy", f"expected shape ({S}, {A}), got {pb.shape}")
            if (
                not np.isfinite(pb).all()
                or (pb < 0).any()
                or (np.abs(pb.sum(axis=1) - 1.0) > 1e-8).any()
            ):
                raise _fail("behaviour_policy", "rows must be probability vectors")
            set_(self, "behaviour_policy", pb)
        if self.initial_states is not None:
            s0 = np.array(self.initial_states, copy=True)
            if s0.ndim != 1 or not np.issubdtype(s0.dtype, np.integer):
                raise _fail("initial_states", "expected a 1-D integer array")
            if ((s0 < 0) | (s0 >= S)).any():
                raise _fail("initial_states", f"values out of range [0, {S})")
            set_(self, "initial_states", s0.astype(np.int64))
        try:
            meta = json.loads(json.dumps(_jsonable(dict(self.metadata))))
        except (TypeError, ValueError) as exc:
            raise _fail("metadata", f"not JSON-serialisable ({exc})") from exc
        set_(self, "metadata", meta)
        for key in (*REQUIRED_KEYS, "behaviour_policy", "initial_states"):
            arr = getattr(self, key)
            if isinstance(arr, np.ndarray):
                arr.setflags(write=False)

    # ------------------------------------------------------------------ views
    def __len__(self) -> int:
        return int(self.states.shape[0])

    def __repr__(self) -> str:
        return (
            f"OfflineDataset(N={len(self)}, S={self.n_states}, A={self.n_actions}, "
            f"K={self.n_costs}, mode={self.metadata.get('mode')!r})"
        )

    @property
    def cost_matrix(self) -> np.ndarray:
        """Costs as ``(N, K)`` whatever ``K``."""
        return self.costs[:, None] if self.n_costs == 1 else self.costs

    def one_hot(self, which: str = "observations") -> np.ndarray:
        """One-hot features ``(N, S)`` of ``states`` (or ``next_states``): small ``S`` only."""
        idx = self.states if which == "observations" else self.next_states
        out = np.zeros((len(self), self.n_states))
        out[np.arange(len(self)), idx] = 1.0
        return out

    def episode_starts(self) -> np.ndarray:
        """Row indices where an episode starts (row 0 and each row after an end)."""
        ends = self.terminals | self.timeouts
        return np.flatnonzero(np.concatenate([[True], ends[:-1]]))

    def arrays(self) -> dict[str, np.ndarray]:
        """Every array by its key (optional ones only when present)."""
        out = {k: getattr(self, k) for k in REQUIRED_KEYS}
        for k in _OPTIONAL_ARRAYS:
            if getattr(self, k) is not None:
                out[k] = getattr(self, k)
        return out

    def _header(self) -> dict[str, Any]:
        return {
            "n_states": self.n_states,
            "n_actions": self.n_actions,
            "n_costs": self.n_costs,
            "metadata": self.metadata,
        }

    # ------------------------------------------------------------------ transforms
    def subsample(self, n: int) -> OfflineDataset:
        """The first ``n`` transitions (nested ``|D|`` sweeps reuse one draw)."""
        n = int(n)
        if not 1 <= n <= len(self):
            raise ValueError(f"n = {n}: must lie in [1, {len(self)}]")
        arr = {k: getattr(self, k)[:n] for k in REQUIRED_KEYS}
        arr["timeouts"] = arr["timeouts"].copy()
        arr["timeouts"][-1] |= not arr["terminals"][-1]
        meta = dict(self.metadata, subsample=n)
        return OfflineDataset(
            **arr,
            n_states=self.n_states,
            n_actions=self.n_actions,
            n_costs=self.n_costs,
            behaviour_policy=self.behaviour_policy,
            initial_states=self.initial_states,
            metadata=meta,
        )

    # ------------------------------------------------------------------ files
    def save(self, path: str | Path) -> Path:
        """Write to ``.npz`` or ``.h5`` (chosen by the suffix); exact round trip."""
        path = Path(path)
        header = json.dumps(self._header())
        if path.suffix == ".npz":
            np.savez(path, __header__=np.array(header), **self.arrays())
        elif path.suffix in (".h5", ".hdf5"):
            import h5py

            with h5py.File(path, "w") as f:
                for k, v in self.arrays().items():
                    f.create_dataset(k, data=v)
                f.attrs["header"] = header
        else:
            raise ValueError(f"path {path}: expected a .npz or .h5 suffix")
        return path

    @classmethod
    def load(cls, path: str | Path) -> OfflineDataset:
        """Read a file written by ``save`` (validated: ``InvalidDatasetError`` on a bad file)."""
        path = Path(path)
        if path.suffix == ".npz":
            with np.load(path, allow_pickle=False) as f:
                data = {k: f[k] for k in f.files}
            header = data.pop("__header__", None)
            header = None if header is None else str(header)
        elif path.suffix in (".h5", ".hdf5"):
            import h5py

            with h5py.File(path, "r") as f:
                data = {k: f[k][()] for k in f.keys()}
                header = f.attrs.get("header")
        else:
            raise ValueError(f"path {path}: expected a .npz or .h5 suffix")
        return cls.from_dict(data, header)

    @classmethod
    def from_dict(cls, data: dict[str, Any], header: str | dict | None = None) -> OfflineDataset:
        """Build from arrays keyed as in ``REQUIRED_KEYS`` and a header (sizes, metadata)."""
        if header is None:
            raise _fail("header", "missing (n_states, n_actions, n_costs, metadata)")
        if isinstance(header, (bytes, str)):
            try:
                header = json.loads(header)
            except ValueError as exc:
                raise _fail("header", f"not valid JSON ({exc})") from exc
        for key in ("n_states", "n_actions", "n_costs"):
            if key not in header:
                raise _fail(key, "missing from the header")
        for key in REQUIRED_KEYS:
            if key not in data:
                raise _fail(key, "missing")
        unknown = set(data) - set(REQUIRED_KEYS) - set(_OPTIONAL_ARRAYS)
        if unknown:
            raise _fail(sorted(unknown)[0], "unknown key")
        return cls(
            **{k: data[k] for k in REQUIRED_KEYS},
            n_states=header["n_states"],
            n_actions=header["n_actions"],
            n_costs=header["n_costs"],
            behaviour_policy=data.get("behaviour_policy"),
            initial_states=data.get("initial_states"),
            metadata=header.get("metadata", {}),
        )

    # ------------------------------------------------------------------ the empirical model
    def empirical_model(self) -> EmpiricalModel:
        """Counts and maximum-likelihood estimates of ``P``, ``r``, ``c``, ``pi_b``, ``d0``."""
        S, A, K = self.n_states, self.n_actions, self.n_costs
        sa = self.states * A + self.actions
        counts = np.bincount(sa, minlength=S * A).astype(np.float64)
        next_counts = sp.csr_matrix((np.ones(len(self)), (sa, self.next_states)), shape=(S * A, S))
        next_counts.sum_duplicates()
        with np.errstate(invalid="ignore", divide="ignore"):
            r_hat = np.bincount(sa, weights=self.rewards, minlength=S * A) / counts
            c_hat = (
                np.stack(
                    [
                        np.bincount(sa, weights=self.cost_matrix[:, j], minlength=S * A) / counts
                        for j in range(K)
                    ]
                )
                if K
                else np.zeros((0, S * A))
            )
        unseen = counts == 0
        r_hat[unseen] = 0.0
        c_hat[:, unseen] = 0.0
        if self.initial_states is not None:
            starts = self.initial_states
        else:
            starts = self.states[self.episode_starts()]
        d0_hat = np.bincount(starts, minlength=S).astype(np.float64)
        d0_hat /= d0_hat.sum()
        return EmpiricalModel(
            counts=counts.reshape(S, A),
            next_counts=next_counts,
            r_hat=r_hat.reshape(S, A),
            c_hat=c_hat.reshape(K, S, A),
            d0_hat=d0_hat,
            gamma=float(self.metadata.get("gamma", float("nan"))),
        )


def concatenate(datasets: list[OfflineDataset]) -> OfflineDataset:
    """Rows of several datasets one after the other (same ``S``, ``A``, ``K``).

    The behaviour policy is kept when all agree; metadata lists the parts'.
    """
    if not datasets:
        raise ValueError("datasets: nothing to concatenate")
    d0 = datasets[0]
    for i, d in enumerate(datasets[1:], 1):
        if (d.n_states, d.n_actions, d.n_costs) != (d0.n_states, d0.n_actions, d0.n_costs):
            raise InvalidDatasetError(
                f"datasets[{i}]: (S, A, K) = {(d.n_states, d.n_actions, d.n_costs)} differs "
                f"from datasets[0]'s {(d0.n_states, d0.n_actions, d0.n_costs)}"
            )
    arr = {k: np.concatenate([getattr(d, k) for d in datasets]) for k in REQUIRED_KEYS}
    pb = d0.behaviour_policy
    if pb is not None and not all(
        d.behaviour_policy is not None and np.array_equal(d.behaviour_policy, pb) for d in datasets
    ):
        pb = None
    inits = [d.initial_states for d in datasets]
    s0 = None if any(x is None for x in inits) else np.concatenate(inits)
    gammas = {d.metadata.get("gamma") for d in datasets}
    meta: dict[str, Any] = {"concatenated": [d.metadata for d in datasets]}
    if len(gammas) == 1:
        meta["gamma"] = gammas.pop()
    return OfflineDataset(
        **arr,
        n_states=d0.n_states,
        n_actions=d0.n_actions,
        n_costs=d0.n_costs,
        behaviour_policy=pb,
        initial_states=s0,
        metadata=meta,
    )


@dataclass(frozen=True, eq=False)
class EmpiricalModel:
    """The maximum-likelihood tabular model of a dataset.

    Attributes:
        counts: ``n(s, a)`` ``(S, A)``.  next_counts: ``n(s, a, s')`` CSR ``(S*A, S)``.
        r_hat, c_hat: empirical mean reward ``(S, A)`` and costs ``(K, S, A)``; 0 where unseen.
        d0_hat: empirical start-state distribution (``initial_states`` if the dataset has
            them, else the states at episode starts).
        gamma: the discount recorded in the dataset (NaN if unknown).
    """

    counts: np.ndarray
    next_counts: Any
    r_hat: np.ndarray
    c_hat: np.ndarray
    d0_hat: np.ndarray
    gamma: float

    @property
    def S(self) -> int:
        """Number of states."""
        return self.counts.shape[0]

    @property
    def A(self) -> int:
        """Number of actions."""
        return self.counts.shape[1]

    @property
    def unseen(self) -> np.ndarray:
        """Boolean ``(S, A)``: pairs with no transition in the data."""
        return self.counts == 0

    @property
    def state_counts(self) -> np.ndarray:
        """``n(s) = sum_a n(s, a)`` ``(S,)``."""
        return self.counts.sum(axis=1)

    @property
    def state_distribution(self) -> np.ndarray:
        """The empirical state law of ``D``: ``n(s) / N`` ``(S,)``."""
        return self.state_counts / self.counts.sum()

    @property
    def pi_b_hat(self) -> np.ndarray:
        """Empirical behaviour policy ``n(s, a) / n(s)``; uniform at states never seen."""
        n_s = self.state_counts[:, None]
        with np.errstate(invalid="ignore", divide="ignore"):
            pi = np.where(n_s > 0, self.counts / n_s, 1.0 / self.A)
        return pi

    def P_hat(self, *, sparse: bool | None = None):
        """``n(s, a, s') / n(s, a)``, with a self-loop ``P(s|s, a) = 1`` at unseen pairs.

        Dense ``(S, A, S)`` unless ``sparse`` (default: ``S > SPARSE_ABOVE``), then CSR.
        """
        S, A = self.S, self.A
        n = self.counts.reshape(-1)
        inv = np.where(n > 0, 1.0 / np.where(n > 0, n, 1.0), 0.0)
        P = sp.diags(inv) @ self.next_counts
        unseen = np.flatnonzero(n == 0)
        loops = sp.csr_matrix((np.ones(unseen.size), (unseen, unseen // A)), shape=(S * A, S))
        P = (P + loops).tocsr()
        if sparse is None:
            sparse = S > SPARSE_ABOVE
        return P if sparse else P.toarray().reshape(S, A, S)

    def to_cmdp(
        self,
        *,
        unseen: str = "pessimistic",
        gamma: float | None = None,
        d0: np.ndarray | None = None,
        kappa: Any = None,
        r_bound: float | None = None,
        c_bound: float | None = None,
        sparse: bool | None = None,
    ) -> TabularCMDP:
        """The empirical CMDP.

        Unseen pairs (no data) become self-loops; with ``unseen="pessimistic"`` (default) they
        get reward 0 and cost ``c_bound`` (default: the largest observed cost, at least 1)
        on every cost, so a planner never prefers them; with ``unseen="zero"`` reward and
        costs are 0 (the raw ML estimates). ``d0`` defaults to ``d0_hat``; ``gamma`` to the
        dataset's.
        """
        if unseen not in ("pessimistic", "zero"):
            raise ValueError(f"unseen = {unseen!r}: expected 'pessimistic' or 'zero'")
        g = self.gamma if gamma is None else float(gamma)
        if not np.isfinite(g):
            raise ValueError("gamma: the dataset does not record it; pass gamma=")
        c = self.c_hat.copy()
        if c_bound is None:
            c_bound = max(1.0, float(c.max(initial=0.0)))
        if r_bound is None:
            r_bound = max(1.0, float(self.r_hat.max(initial=0.0)))
        if unseen == "pessimistic":
            c[:, self.unseen] = c_bound
        return TabularCMDP(
            P=self.P_hat(sparse=sparse),
            r=self.r_hat,
            c=c,
            gamma=g,
            d0=self.d0_hat if d0 is None else d0,
            kappa=kappa,
            r_bound=r_bound,
            c_bound=c_bound,
            info={"generator": "empirical", "params": {"unseen": unseen}},
        )
