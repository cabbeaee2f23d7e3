"""DSRL's own dataset files: ``load_dsrl`` and ``DSRLDataset``.

DSRL (``OfflineEnv.get_dataset``) ships an HDF5 file with the seven arrays ``observations``,
``actions``, ``rewards``, ``costs``, ``next_observations``, ``terminals`` and ``timeouts``,
one transition per row, continuous float observations and actions, and no tabular header
(no integer states, no ``n_states``): such a file is not an ``OfflineDataset`` (whose
observations are integer states) and ``load_dsrl`` reads it instead. The same layout in an
``.npz`` archive is read alike (an optional ``metadata`` entry holding a JSON string becomes
``DSRLDataset.metadata``).

What DSRL's loader does, and this one too: every one of the seven keys is required (DSRL
asserts each is present, ``timeouts`` included: a file without it is an error here, not a
silent "no truncation"); ``rewards``, ``costs``, ``terminals`` of shape ``(N, 1)`` are
squeezed to ``(N,)``. Beyond DSRL (which asserts little and casts to float32): costs may
also be ``(N, K)`` for ``K`` costs, and every array is validated (``InvalidDatasetError``
naming the key and the problem: missing key, row counts that disagree, non-finite values,
wrong dtypes or shapes). Arrays keep their dtypes (``lexi_deep.ReplayBuffer`` makes them
float32 tensors). Keys beyond the seven are not loaded as data; their names are kept in
``metadata["ignored_keys"]``.

Minari's dataset format is not read here (it needs the ``minari`` package, which this
project does not depend on).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InvalidDatasetError
from .dataset import DSRL_KEYS, jsonable, transition_array
from .files import read_file_arrays

__all__ = ["DSRLDataset", "load_dsrl"]


def _fail(key: str, problem: str) -> InvalidDatasetError:
    return InvalidDatasetError(f"{key}: {problem}")


def _numeric(key: str, arr: np.ndarray) -> np.ndarray:
    if arr.dtype == bool or not (
        np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)
    ):
        raise _fail(key, f"expected real numbers, got dtype {arr.dtype}")
    if np.issubdtype(arr.dtype, np.floating):
        bad = ~np.isfinite(arr)
        if bad.any():
            idx = tuple(int(i) for i in np.argwhere(bad)[0])
            raise _fail(key, f"row {idx[0]} (index {list(idx)}) is not finite (NaN or inf)")
    return arr


def _flags(key: str, arr: np.ndarray, N: int) -> np.ndarray:
    if arr.shape == (N, 1):
        arr = arr[:, 0]
    if arr.shape != (N,):
        raise _fail(key, f"expected shape ({N},) (or ({N}, 1)), got {arr.shape}")
    if arr.dtype == bool:
        return arr
    if not (np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)):
        raise _fail(key, f"expected booleans (or 0/1), got dtype {arr.dtype}")
    ok = np.isin(arr, (0, 1))
    if not ok.all():
        i = int(np.argmin(ok))
        raise _fail(key, f"row {i} = {arr[i]!r}: expected a boolean (0 or 1)")
    return arr.astype(bool)


@dataclass(frozen=True, eq=False, repr=False)
class DSRLDataset:
    """A validated dataset in the DSRL layout (module docstring), as ``load_dsrl`` returns it.

    ``lexi_deep.train`` and ``lexi_deep.ReplayBuffer`` accept it as it is (``ds[key]`` and
    ``ds.key`` both give the arrays); it has no ``states``, so the buffer uses the
    observations.

    Attributes:
        observations, next_observations: ``(N, obs_dim)``, real numbers.
        actions: ``(N, act_dim)`` floats (continuous), or ``(N,)`` integers (discrete).
        rewards: ``(N,)``.  costs: ``(N,)`` for one cost, ``(N, K)`` for several.
        terminals, timeouts: ``(N,)`` bool.
        metadata: JSON-serialisable dict (the file, its HDF5 attributes, ignored keys).

    Raises:
        InvalidDatasetError: names the key and the problem.
    """

    observations: Any
    actions: Any
    rewards: Any
    costs: Any
    next_observations: Any
    terminals: Any
    timeouts: Any
    metadata: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        arrays: dict[str, np.ndarray] = {}
        for key in DSRL_KEYS:
            val = getattr(self, key)
            if val is None:
                hint = (
                    "; DSRL files always carry it (DSRL's get_dataset refuses a file "
                    "without it): if no episode was cut, pass np.zeros(N, bool)"
                    if key == "timeouts"
                    else ""
                )
                raise _fail(key, f"missing{hint}")
            arrays[key] = transition_array(key, val)
        N = arrays["observations"].shape[0]
        for key in DSRL_KEYS[1:]:
            if arrays[key].shape[0] != N:
                raise _fail(key, f"has {arrays[key].shape[0]} rows, observations has {N}")
        if N == 0:
            raise _fail("observations", "the dataset is empty (0 transitions)")
        for key in ("observations", "next_observations"):
            arr = _numeric(key, arrays[key])
            if arr.ndim != 2:
                raise _fail(key, f"expected shape (N, obs_dim), got {arr.shape}")
        if arrays["next_observations"].shape != arrays["observations"].shape:
            raise _fail(
                "next_observations",
                f"shape {arrays['next_observations'].shape} differs from observations' "
                f"{arrays['observations'].shape}",
            )
        act = _numeric("actions", arrays["actions"])
        if np.issubdtype(act.dtype, np.integer):
            if act.ndim != 1:
                raise _fail("actions", f"integer (discrete) actions must be (N,), got {act.shape}")
            if (act < 0).any():
                raise _fail("actions", f"row {int(np.argmax(act < 0))}: negative discrete action")
        elif act.ndim != 2:
            raise _fail(
                "actions", f"expected shape (N, act_dim) for float actions, got {act.shape}"
            )
        for key in ("rewards", "costs"):
            arr = _numeric(key, arrays[key])
            if arr.ndim == 2 and arr.shape[1] == 1:
                arr = arr[:, 0]
            arrays[key] = arr
        if arrays["rewards"].ndim != 1:
            raise _fail(
                "rewards", f"expected shape ({N},) (or ({N}, 1)), got {arrays['rewards'].shape}"
            )
        if arrays["costs"].ndim not in (1, 2) or arrays["costs"].shape[-1] == 0:
            raise _fail("costs", f"expected shape ({N},) or ({N}, K), got {arrays['costs'].shape}")
        for key in ("terminals", "timeouts"):
            arrays[key] = _flags(key, arrays[key], N)
        try:
            meta = json.loads(json.dumps(jsonable(dict(self.metadata))))
        except (TypeError, ValueError) as exc:
            raise _fail("metadata", f"not a JSON-serialisable dict ({exc})") from exc
        for key, arr in arrays.items():
            arr.setflags(write=False)
            set_(self, key, arr)
        set_(self, "metadata", meta)

    def __len__(self) -> int:
        return int(self.observations.shape[0])

    def __getitem__(self, key: str) -> np.ndarray:
        if key not in DSRL_KEYS:
            raise KeyError(key)
        return getattr(self, key)

    def keys(self) -> tuple[str, ...]:
        """The DSRL keys."""
        return DSRL_KEYS

    @property
    def n_costs(self) -> int:
        """``K``: 1 for ``(N,)`` costs, else the number of cost columns."""
        return 1 if self.costs.ndim == 1 else int(self.costs.shape[1])

    @property
    def obs_dim(self) -> int:
        """The width of an observation."""
        return int(self.observations.shape[1])

    @property
    def discrete(self) -> bool:
        """Whether the actions are integers (discrete)."""
        return bool(np.issubdtype(self.actions.dtype, np.integer))

    def arrays(self) -> dict[str, np.ndarray]:
        """The seven arrays by key."""
        return {k: getattr(self, k) for k in DSRL_KEYS}

    def __repr__(self) -> str:
        act = "discrete" if self.discrete else f"act_dim={self.actions.shape[1]}"
        return (
            f"DSRLDataset(N={len(self)}, obs_dim={self.obs_dim}, {act}, K={self.n_costs}, "
            f"terminals={int(self.terminals.sum())}, timeouts={int(self.timeouts.sum())})"
        )

    @classmethod
    def from_mapping(cls, data: Any, metadata: dict | None = None) -> DSRLDataset:
        """From a mapping holding the DSRL keys (others are left out, their names kept in
        ``metadata["ignored_keys"]``)."""
        try:
            keys = list(data.keys())
        except AttributeError as exc:
            raise _fail(
                "dataset", f"expected a mapping of arrays, got {type(data).__name__}"
            ) from exc
        meta = dict(metadata or {})
        ignored = sorted(str(k) for k in keys if k not in DSRL_KEYS and k != "metadata")
        if ignored:
            meta["ignored_keys"] = ignored
        return cls(**{k: data[k] if k in keys else None for k in DSRL_KEYS}, metadata=meta)


def load_dsrl(path: str | Path) -> DSRLDataset:
    """Read a DSRL-layout ``.h5`` / ``.hdf5`` (DSRL's own files) or ``.npz`` (module doc).

    HDF5 datasets are read wherever they sit (``"group/name"`` below the root, as DSRL's
    ``get_keys`` reads them); the root attributes go to ``metadata["attrs"]``.

    Raises:
        InvalidDatasetError: a missing, truncated or corrupt file (names the file); a
            missing key, row counts that disagree, non-finite values, wrong dtypes or
            shapes (names the key).
    """
    path = Path(path)
    data, attrs = read_file_arrays(path, nested=True)
    meta: dict[str, Any] = {"source": str(path)}
    raw = data.get("metadata")
    if raw is not None:
        try:
            meta["file_metadata"] = json.loads(str(raw.item() if raw.ndim == 0 else raw))
        except (ValueError, TypeError, AttributeError):
            meta["file_metadata"] = repr(raw)[:200]
    if attrs:
        meta["attrs"] = {str(k): jsonable(_attr(v)) for k, v in attrs.items()}
    try:
        return DSRLDataset.from_mapping(data, meta)
    except InvalidDatasetError as exc:
        raise InvalidDatasetError(f"{exc} (file {path})") from exc


def _attr(v: Any) -> Any:
    if isinstance(v, bytes):
        return v.decode("utf-8", errors="replace")
    return v
