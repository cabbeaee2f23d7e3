"""The offline dataset: ``OfflineDataset``, its validation, views, files and empirical model.

A dataset is one transition per row in the DSRL layout (``observations``, ``actions``,
``rewards``, ``costs``, ``next_observations``, ``terminals``, ``timeouts``) plus the tabular
extras ``states`` / ``next_states`` (int64) and metadata. ``observations`` is the integer
state written as a float64 column ``(N, 1)`` (exact for any ``S < 2**53``); a one-hot
encoding would be ``(N, S)`` and is left to the consumer (``OfflineDataset.one_hot``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..errors import InvalidDatasetError
from .empirical import EmpiricalModel
from .files import read_arrays, write_arrays

__all__ = [
    "DSRL_KEYS",
    "REQUIRED_KEYS",
    "OfflineDataset",
    "concatenate",
    "jsonable",
    "transition_array",
    "looks_like_dsrl",
]

#: The DSRL layout: one transition per row; ``costs`` is ``(N,)`` for one cost, ``(N, K)``
#: for several.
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


def looks_like_dsrl(keys: Any) -> bool:
    """Whether a file's keys hold the DSRL layout (the DSRL keys, ``timeouts`` aside) without
    the tabular ``states`` / ``next_states``: a file for ``load_dsrl``, not for
    ``OfflineDataset.load``."""
    keys = set(keys)
    return set(DSRL_KEYS) - {"timeouts"} <= keys and not ({"states", "next_states"} & keys)


def jsonable(x: Any) -> Any:
    """``x`` with numpy scalars and arrays turned into JSON-compatible Python values
    (non-finite floats as their ``repr``): what dataset metadata is stored as."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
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


def transition_array(key: str, val: Any) -> np.ndarray:
    """``val`` copied as an array with one row per transition; ``InvalidDatasetError`` naming
    ``key`` if it cannot be read as one, is complex, or is a scalar."""
    try:
        arr = np.array(val, copy=True)
    except (TypeError, ValueError) as exc:
        raise _fail(key, f"cannot be read as an array ({exc})") from exc
    if arr.dtype.kind == "c":
        raise _fail(key, "complex values are not allowed")
    if arr.ndim == 0:
        raise _fail(key, "expected an array with one row per transition, got a scalar")
    return arr


@dataclass(frozen=True, eq=False, repr=False)
class OfflineDataset:
    """Offline transitions in the DSRL layout with tabular extras (module docstring).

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
        sizes = []
        for key in ("n_states", "n_actions", "n_costs"):
            v = getattr(self, key)
            try:
                iv = int(v)
                ok = iv == v
            except (TypeError, ValueError, OverflowError):
                ok = False
            if not ok:
                raise _fail(key, f"expected an integer, got {v!r}")
            sizes.append(iv)
        S, A, K = sizes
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
            arr = transition_array(key, val)
            if N is None:
                N = arr.shape[0]
            elif arr.shape[0] != N:
                raise _fail(key, f"length {arr.shape[0]} differs from observations' {N}")
            set_(self, key, arr)
        if N == 0:
            raise _fail("observations", "the dataset is empty")
        for key in ("observations", "next_observations", "rewards", "costs"):
            arr = getattr(self, key)
            if arr.dtype == bool or not (
                np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)
            ):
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
                if (
                    not (
                        np.issubdtype(arr.dtype, np.integer)
                        or np.issubdtype(arr.dtype, np.floating)
                    )
                    or not np.isin(arr, (0, 1)).all()
                ):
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
            if getattr(getattr(self.behaviour_policy, "dtype", None), "kind", None) == "c":
                raise _fail("behaviour_policy", "complex values are not allowed")
            try:
                pb = np.array(self.behaviour_policy, dtype=np.float64, copy=True)
            except (TypeError, ValueError) as exc:
                raise _fail("behaviour_policy", f"not an array of numbers ({exc})") from exc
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
            try:
                s0 = np.array(self.initial_states, copy=True)
            except (TypeError, ValueError) as exc:
                raise _fail("initial_states", f"not an array ({exc})") from exc
            if s0.ndim != 1 or not np.issubdtype(s0.dtype, np.integer):
                raise _fail("initial_states", "expected a 1-D integer array")
            if ((s0 < 0) | (s0 >= S)).any():
                raise _fail("initial_states", f"values out of range [0, {S})")
            set_(self, "initial_states", s0.astype(np.int64))
        try:
            meta = json.loads(json.dumps(jsonable(dict(self.metadata or {}))))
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
        return write_arrays(path, self.arrays(), json.dumps(self._header()))

    @classmethod
    def load(cls, path: str | Path) -> OfflineDataset:
        """Read a file written by ``save`` (validated: ``InvalidDatasetError`` on a bad file).

        Raises:
            InvalidDatasetError: a missing, truncated or corrupt file; a DSRL-layout file
                (continuous observations, no tabular header: read it with ``load_dsrl``);
                any validation failure (the key and the problem first, then the file).
        """
        data, header = read_arrays(path)
        if header is None and looks_like_dsrl(data):
            raise InvalidDatasetError(
                f"{path}: header: missing (n_states, n_actions, n_costs, metadata): this is a "
                "DSRL-layout file with continuous observations (no integer states); use "
                "lexi_tabular.load_dsrl(path) (lexi_tabular.data.load_dsrl)"
            )
        try:
            return cls.from_dict(data, header)
        except InvalidDatasetError as exc:
            raise InvalidDatasetError(f"{exc} (file {path})") from exc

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
        if not isinstance(header, dict):
            raise _fail("header", f"expected a JSON object, got {type(header).__name__}")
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
