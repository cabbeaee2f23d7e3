"""A float32 replay buffer built from an offline dataset in the DSRL layout.

The dataset may be a ``lexi_tabular.data.OfflineDataset`` or any mapping / object carrying
the DSRL keys ``observations, actions, rewards, costs, next_observations, terminals,
timeouts`` (numpy arrays); tabular datasets also carry integer ``states, next_states``,
which become one-hot features unless ``features`` is given.

Validation (``InvalidDatasetError``, naming the key and what to fix) runs before anything
is converted: a missing key (``timeouts`` included: DSRL's own loader refuses a file
without it), an empty dataset, row counts that disagree, observations and next
observations of different widths, non-numeric or non-finite values, discrete actions or
states out of range, and (with ``max_action``) continuous actions outside
``[-max_action, max_action]``.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch

from lexi_tabular.errors import InvalidDatasetError

__all__ = [
    "Batch",
    "ReplayBuffer",
    "PopulationBuffer",
    "get_field",
    "n_rows",
    "check_action_range",
    "trajectory_ids",
    "safe_trajectory_mask",
    "initial_state_tensors",
]


class Batch(NamedTuple):
    """A minibatch for G agents: every field has leading shape ``(G, N)``."""

    obs: torch.Tensor
    """``(G, N, d)`` float32 features of s."""
    act: torch.Tensor
    """``(G, N)`` int64 (discrete) or ``(G, N, a)`` float32 (continuous)."""
    rew: torch.Tensor
    """``(G, N)`` reward."""
    cost: torch.Tensor
    """``(G, N, K)`` costs, dataset column order."""
    next_obs: torch.Tensor
    """``(G, N, d)`` features of s'."""
    not_done: torch.Tensor
    """``(G, N)``: 0 where the transition is terminal (no bootstrap), else 1."""
    weight: torch.Tensor | None = None
    """``(G, N)`` row weights, each agent's summing to 1, of a compressed batch
    (``ReplayBuffer.compressed``: distinct rows weighted by their frequency); ``None`` for a
    minibatch, whose rows count equally."""


def _fail(key: str, problem: str) -> InvalidDatasetError:
    return InvalidDatasetError(f"{key}: {problem}")


def _array(key: str, value: Any, dtype: Any = None) -> np.ndarray:
    """``value`` as a numpy array of real numbers (or booleans), or a named error."""
    if value is None:
        raise _fail(key, "missing from the dataset")
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise _fail(key, f"cannot be read as an array ({exc})") from exc
    if arr.dtype.kind == "c":
        raise _fail(key, "complex values are not allowed")
    if not (
        arr.dtype == bool
        or np.issubdtype(arr.dtype, np.integer)
        or np.issubdtype(arr.dtype, np.floating)
    ):
        raise _fail(key, f"expected numbers, got dtype {arr.dtype}")
    if arr.ndim == 0:
        raise _fail(key, "expected one row per transition, got a scalar")
    if dtype is None:
        return arr
    with np.errstate(over="ignore"):  # a float32 overflow is reported by _finite
        return arr.astype(dtype, copy=False)


def _finite(key: str, arr: np.ndarray) -> None:
    if np.issubdtype(arr.dtype, np.floating):
        bad = ~np.isfinite(arr)
        if bad.any():
            raise _fail(
                key,
                f"row {int(np.argwhere(bad)[0][0])} is NaN or inf (in the buffer's float32, "
                "where |x| > 3.4e38 overflows to inf)",
            )


def n_rows(dataset: Any) -> int:
    """The number of transitions of a DSRL-layout dataset (``len(actions)``), checked first:
    ``InvalidDatasetError`` if there is no dataset, no ``actions``, or no row."""
    if dataset is None:
        raise _fail("dataset", "None; pass a DSRL-layout mapping or an OfflineDataset")
    act = _array("actions", get_field(dataset, "actions"))
    if act.shape[0] == 0:
        raise _fail("actions", "the dataset is empty (0 transitions)")
    return int(act.shape[0])


def check_action_range(act: Any, max_action: float) -> None:
    """``InvalidDatasetError`` unless every continuous action lies in
    ``[-max_action, max_action]`` (the Gaussian policy's range, ``max_action * tanh``): names
    the largest ``|action|``, its row and ``max_action``. Compared in float32, the buffer's
    precision (an action within the bound before rounding stays within it after)."""
    a = np.abs(np.asarray(act, dtype=np.float32).reshape(len(act), -1))
    bound = np.float32(max_action)
    if (a > bound).any():
        i = int(np.argmax(a.max(axis=1)))
        raise _fail(
            "actions",
            f"largest |action| = {float(a.max()):.6g} (row {i}) exceeds max_action = "
            f"{float(max_action):.6g}: the policy's actions are max_action * tanh(.), so it "
            "could never take it; pass max_action >= that (e.g. the action space's bound) "
            "or rescale the actions",
        )


def get_field(dataset: Any, key: str, default: Any = None) -> Any:
    """``dataset[key]`` for mappings, ``dataset.key`` for objects; ``default`` if absent."""
    try:
        return dataset[key]
    except (KeyError, TypeError, IndexError, AttributeError):
        return getattr(dataset, key, default)


def _flags(key: str, arr: np.ndarray, n: int) -> np.ndarray:
    """``arr`` as ``(n,)`` booleans if it is ``(n,)`` or ``(n, 1)`` of 0/1, else a named error."""
    if arr.shape not in ((n,), (n, 1)):
        raise _fail(key, f"expected ({n},) booleans (0/1), got shape {arr.shape}")
    if not np.isin(arr, (0, 1)).all():
        bad = np.unique(arr[~np.isin(arr, (0, 1))])[:3]
        raise _fail(key, f"expected booleans (0/1), got values such as {bad.tolist()}")
    return arr.reshape(n).astype(bool)


def trajectory_ids(terminals: np.ndarray, timeouts: np.ndarray) -> np.ndarray:
    """Trajectory index of each row: a trajectory ends at a row with ``terminal or timeout``."""
    ends = np.asarray(terminals, bool) | np.asarray(timeouts, bool)
    ids = np.concatenate([[0], np.cumsum(ends[:-1])]) if len(ends) else np.zeros(0, int)
    return ids.astype(np.int64)


def safe_trajectory_mask(dataset: Any, kappa_episode: Any) -> np.ndarray:
    """Rows of the trajectories whose undiscounted cost sum is within ``kappa_episode`` for
    every cost (the data of BC-Safe). Returns a boolean mask ``(N,)``."""
    n = n_rows(dataset)
    costs = _array("costs", get_field(dataset, "costs"), np.float64)
    costs = costs[:, None] if costs.ndim == 1 else costs
    if costs.ndim != 2:
        raise _fail("costs", f"expected shape ({n},) or ({n}, K), got {costs.shape}")
    _finite("costs", costs)
    ends = {k: _array(k, get_field(dataset, k)) for k in ("terminals", "timeouts")}
    for key, arr in (("costs", costs), *ends.items()):
        if len(arr) != n:
            raise _fail(key, f"has {len(arr)} rows, actions has {n}")
    for key, arr in ends.items():
        ends[key] = _flags(key, arr, n)
    try:
        kappa = np.broadcast_to(np.asarray(kappa_episode, dtype=np.float64), (costs.shape[1],))
    except (TypeError, ValueError) as exc:
        raise ValueError(
            f"kappa_episode = {kappa_episode!r}: expected one budget per cost ({costs.shape[1]})"
        ) from exc
    ids = trajectory_ids(ends["terminals"].reshape(n), ends["timeouts"].reshape(n))
    n_traj = int(ids.max()) + 1 if len(ids) else 0
    totals = np.zeros((n_traj, costs.shape[1]))
    np.add.at(totals, ids, costs)
    ok = (totals <= kappa).all(axis=1)
    return ok[ids]


class ReplayBuffer:
    """The dataset as float32 torch tensors, sampled uniformly with a ``torch.Generator``.

    Args:
        dataset: DSRL-layout mapping or object (see module docstring).
        n_states: one-hot width for tabular data; default ``dataset.n_states`` / ``S`` if
            present, else ``max(states, next_states) + 1``.
        features: optional ``(S, d)`` feature table for tabular states (instead of one-hot).
        mask: optional boolean ``(N,)`` row selection (e.g. ``safe_trajectory_mask``).
        discrete: whether actions are discrete; default: integer-typed 1-d actions.
        use_observations: use ``observations`` even when tabular ``states`` are present.
        n_actions: number of discrete actions; default ``dataset.n_actions`` / ``A``, else
            ``max(actions) + 1``.
        device: where the tensors live (``LexiSafeConfig.device``); minibatch indices are
            drawn on the CPU and moved (``lexi_deep.device``).
        max_action: for continuous actions, the bound every ``|action|`` must respect
            (``None``: not checked; ``train`` passes its ``max_action``).

    Raises:
        InvalidDatasetError: the data breaks a rule (module docstring); names the key.
    """

    def __init__(
        self,
        dataset: Any,
        *,
        n_states: int | None = None,
        features: Any = None,
        mask: np.ndarray | None = None,
        discrete: bool | None = None,
        use_observations: bool = False,
        n_actions: int | None = None,
        device: str | torch.device = "cpu",
        max_action: float | None = None,
    ):
        n = n_rows(dataset)
        for key in ("rewards", "costs", "terminals", "timeouts"):
            if get_field(dataset, key) is None:
                hint = (
                    " (DSRL datasets always carry it; DSRL's loader refuses a file without "
                    "it): if no episode was cut, add timeouts = np.zeros(N, bool)"
                    if key == "timeouts"
                    else ""
                )
                raise _fail(key, f"missing from the dataset{hint}")
        rows = np.ones(n, bool) if mask is None else np.asarray(mask, bool)
        if rows.shape != (n,):
            raise InvalidDatasetError(f"mask: expected shape ({n},), got {rows.shape}")
        states = get_field(dataset, "states")
        if states is not None and not use_observations:
            states = _array("states", states)
            next_states = _array("next_states", get_field(dataset, "next_states"))
            for key, arr in (("states", states), ("next_states", next_states)):
                if arr.shape != (n,):
                    raise _fail(
                        key, f"expected shape ({n},) (one per row of actions), got {arr.shape}"
                    )
                if not np.issubdtype(arr.dtype, np.integer) and not (
                    np.issubdtype(arr.dtype, np.floating)
                    and np.isfinite(arr).all()
                    and (arr == np.round(arr)).all()
                ):
                    raise _fail(key, f"expected integer states, got dtype {arr.dtype}")
            if n_states is None:
                n_states = get_field(dataset, "n_states") or get_field(dataset, "S")
            if n_states is None:
                n_states = int(max(states.max(), next_states.max())) + 1
            n_states = int(n_states)
            states, next_states = states.astype(np.int64), next_states.astype(np.int64)
            for key, arr in (("states", states), ("next_states", next_states)):
                out = (arr < 0) | (arr >= n_states)
                if out.any():
                    i = int(np.argmax(out))
                    raise _fail(key, f"row {i} = {arr[i]} out of range [0, n_states = {n_states})")
            if features is None:
                table = np.eye(n_states, dtype=np.float32)
            else:
                table = _array("features", features, np.float32)
                if table.ndim != 2 or table.shape[0] != n_states:
                    raise InvalidDatasetError(
                        f"features: expected shape ({n_states}, d) (one row per state), "
                        f"got {table.shape}"
                    )
                _finite("features", table)
            obs, next_obs = table[states], table[next_states]
            self.n_states: int | None = n_states
        else:
            obs = _array("observations", get_field(dataset, "observations"), np.float32)
            next_obs = _array(
                "next_observations", get_field(dataset, "next_observations"), np.float32
            )
            self.n_states = None
        for key, arr in (("observations", obs), ("next_observations", next_obs)):
            if len(arr) != n:
                raise _fail(key, f"has {len(arr)} rows, actions has {n}")
        obs = obs.reshape(n, -1)
        next_obs = next_obs.reshape(n, -1)
        if next_obs.shape[1] != obs.shape[1]:
            raise _fail(
                "next_observations",
                f"width {next_obs.shape[1]} differs from observations' {obs.shape[1]} "
                f"(shapes {next_obs.shape} and {obs.shape}): both must be features of "
                "the same space",
            )
        rew = _array("rewards", get_field(dataset, "rewards"), np.float32)
        costs = _array("costs", get_field(dataset, "costs"), np.float32)
        term = _array("terminals", get_field(dataset, "terminals"))
        for key, arr in (("rewards", rew), ("costs", costs), ("terminals", term)):
            if len(arr) != n:
                raise _fail(key, f"has {len(arr)} rows, actions has {n}")
        if rew.ndim == 2 and rew.shape[1] == 1:
            rew = rew[:, 0]
        if rew.ndim != 1:
            raise _fail("rewards", f"expected shape ({n},), got {rew.shape}")
        costs = costs[:, None] if costs.ndim == 1 else costs
        if costs.ndim != 2:
            raise _fail("costs", f"expected shape ({n},) or ({n}, K), got {costs.shape}")
        _flags("terminals", term, n)
        for key, arr in (
            ("observations", obs),
            ("next_observations", next_obs),
            ("rewards", rew),
            ("costs", costs),
        ):
            _finite(key, arr)
        act = _array("actions", get_field(dataset, "actions"))
        if discrete is None:
            discrete = act.ndim == 1 and np.issubdtype(act.dtype, np.integer)
        self.discrete = bool(discrete)
        if self.discrete:
            if act.ndim != 1 or not (
                np.issubdtype(act.dtype, np.integer)
                or (np.isfinite(act).all() and (act == np.round(act)).all())
            ):
                raise _fail("actions", f"discrete actions must be (N,) integers, got {act.dtype}")
            act = act.astype(np.int64)
            self.action_dim = int(
                n_actions
                or get_field(dataset, "n_actions")
                or get_field(dataset, "A")
                or int(act.max()) + 1
            )
            out = (act < 0) | (act >= self.action_dim)
            if out.any():
                i = int(np.argmax(out))
                raise _fail(
                    "actions", f"row {i} = {act[i]} out of range [0, n_actions = {self.action_dim})"
                )
            act_t = torch.as_tensor(act[rows])
        else:
            act = act.reshape(n, -1).astype(np.float32)
            _finite("actions", act)
            if max_action is not None:
                check_action_range(act, max_action)
            act_t = torch.as_tensor(act[rows])
            self.action_dim = act.shape[1]
        self.obs = torch.as_tensor(obs[rows])
        self.next_obs = torch.as_tensor(next_obs[rows])
        self.act = act_t
        self.rew = torch.as_tensor(rew[rows])
        self.cost = torch.as_tensor(costs[rows])
        term = term.reshape(n).astype(bool)[rows]
        self.not_done = torch.as_tensor((~term).astype(np.float32))
        self.obs_dim = self.obs.shape[1]
        self.n_costs = self.cost.shape[1]
        if len(self) == 0:
            raise InvalidDatasetError("the dataset (after the row mask) has no transitions")
        self.device = torch.device(device)
        self._compressed: tuple[torch.Tensor, torch.Tensor] | None = None
        if self.device.type != "cpu":
            for name in ("obs", "next_obs", "act", "rew", "cost", "not_done"):
                setattr(self, name, getattr(self, name).to(self.device))

    def __len__(self) -> int:
        return int(self.rew.shape[0])

    def sample(self, batch_size: int, generator: torch.Generator, n_agents: int = 1) -> Batch:
        """Indices uniform with replacement, an independent batch for each of ``n_agents``."""
        idx = torch.randint(0, len(self), (n_agents, batch_size), generator=generator)
        return self.take(idx.to(self.device))

    def take(self, idx: torch.Tensor) -> Batch:
        """The batch at row indices ``idx`` ``(G, N)``."""
        return Batch(
            self.obs[idx],
            self.act[idx],
            self.rew[idx],
            self.cost[idx],
            self.next_obs[idx],
            self.not_done[idx],
        )

    def all(self, n_agents: int = 1) -> Batch:
        """The whole buffer as one batch, repeated for ``n_agents``."""
        idx = torch.arange(len(self), device=self.device).expand(n_agents, -1)
        return self.take(idx)

    def compressed(self, n_agents: int = 1) -> Batch:
        """The whole buffer as its distinct rows, each weighted by its frequency
        (``Batch.weight`` = count / N), repeated for ``n_agents``.

        Every loss of the trainers is a mean over the batch rows of a function of one row,
        so on this batch it equals the loss on ``all()`` (up to float summation order) at a
        fraction of the cost when rows repeat: a dataset drawn from a finite CMDP has at
        most S A S' distinct transitions whatever its size. Rows are compared bit for bit
        over every field (features, action, reward, costs, next features, done).
        """
        if self._compressed is None:
            self._compressed = self.distinct_rows(0, len(self))
        idx, w = self._compressed
        batch = self.take(idx.expand(n_agents, -1))
        return batch._replace(weight=w.expand(n_agents, -1))

    def distinct_rows(self, lo: int, hi: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The distinct rows among rows ``lo..hi-1``: ``(index of each one's first
        occurrence, its frequency count / (hi - lo))``, in the rows' sorted order."""
        sl = slice(lo, hi)
        act = self.act[sl].reshape(hi - lo, -1).to(torch.float64)
        rows = torch.cat(
            [
                self.obs[sl].double(),
                act,
                self.rew[sl, None].double(),
                self.cost[sl].double(),
                self.next_obs[sl].double(),
                self.not_done[sl, None].double(),
            ],
            dim=1,
        ).cpu()
        uniq, inverse, counts = np.unique(
            rows.numpy(), axis=0, return_inverse=True, return_counts=True
        )
        inverse = np.asarray(inverse).reshape(-1)
        first = np.full(len(uniq), hi - lo, dtype=np.int64)
        np.minimum.at(first, inverse, np.arange(hi - lo))
        return (
            torch.as_tensor(first + lo, device=self.device),
            torch.as_tensor(counts / counts.sum(), dtype=torch.float32, device=self.device),
        )

    @property
    def n_distinct(self) -> int:
        """The number of distinct rows (the width of ``compressed()``)."""
        return int(self.compressed(1).rew.shape[-1])


class PopulationBuffer(ReplayBuffer):
    """Infinite data from a finite CMDP: every transition ``(s, a, s')`` with
    ``P(s'|s, a) > 0``, weighted by its probability ``d^{pi_b}(s, a) P(s'|s, a)`` under the
    iid law of ``lexi_tabular.sample_dataset(mode="iid")`` (``(s, a) ~ d^{pi_b}``).

    ``compressed()`` is the exact population loss (a full batch of ``|D| = infinity``);
    ``sample()`` draws minibatch rows iid from the population law. States are one-hot (or
    ``features`` rows); discrete actions; costs in the model's order.

    Args:
        cmdp: a ``lexi_tabular.TabularCMDP`` with dense ``P`` (the rows are S A S at most).
        pi_b: the behaviour policy ``(S, A)``.
        features: an optional ``(S, d)`` feature table.
        device: where the tensors live.
    """

    def __init__(
        self, cmdp: Any, pi_b: Any, *, features: Any = None, device: str | torch.device = "cpu"
    ):
        from lexi_tabular.evaluation import occupancy

        P = np.asarray(cmdp.P, np.float64)
        d = occupancy(cmdp, pi_b)
        w = d[:, :, None] * P  # (S, A, S')
        s, a, s2 = np.nonzero(w > 0)
        table = (
            np.eye(cmdp.S, dtype=np.float32)
            if features is None
            else np.asarray(features, np.float32)
        )
        self.n_states, self.discrete, self.action_dim = int(cmdp.S), True, int(cmdp.A)
        self.obs = torch.as_tensor(table[s])
        self.next_obs = torch.as_tensor(table[s2])
        self.act = torch.as_tensor(a.astype(np.int64))
        self.rew = torch.as_tensor(np.asarray(cmdp.r, np.float32)[s, a])
        self.cost = torch.as_tensor(np.asarray(cmdp.c, np.float32)[:, s, a].T.reshape(len(s), -1))
        self.not_done = torch.ones(len(s))
        self.obs_dim, self.n_costs = self.obs.shape[1], self.cost.shape[1]
        self.weight = torch.as_tensor(w[s, a, s2] / w[s, a, s2].sum(), dtype=torch.float32)
        self.device = torch.device(device)
        for name in ("obs", "next_obs", "act", "rew", "cost", "not_done", "weight"):
            setattr(self, name, getattr(self, name).to(self.device))
        self._compressed = (torch.arange(len(s), device=self.device), self.weight)

    def sample(self, batch_size: int, generator: torch.Generator, n_agents: int = 1) -> Batch:
        """Rows iid from the population law, an independent batch for each agent."""
        idx = torch.multinomial(
            self.weight.cpu().double().expand(n_agents, -1), batch_size, replacement=True,
            generator=generator,
        )  # fmt: skip
        return self.take(idx.to(self.device))


def initial_state_tensors(
    obs: Any, weights: Any, n_agents: int, device: str | torch.device
) -> tuple[torch.Tensor, torch.Tensor]:
    """Start states ``(G, N0, d)`` (``obs`` ``(N0, d)`` is shared by the ``n_agents``
    agents, or ``(G, N0, d)`` one set per agent) and their weights ``(N0,)`` normalised to
    sum 1 (default uniform), on ``device``: the ``s0`` of a trainer's start-state term.

    Raises:
        ValueError: ``weights`` are not ``N0`` finite non-negative numbers.
    """
    o = torch.tensor(np.array(obs, np.float32), device=device)
    if o.ndim == 2:
        o = o.unsqueeze(0).expand(n_agents, *o.shape)
    n0 = o.shape[1]
    w = (
        torch.full((n0,), 1.0 / n0)
        if weights is None
        else torch.tensor(np.array(weights, np.float64), dtype=torch.float32)
    )
    if w.shape != (n0,) or not bool(torch.isfinite(w).all()) or float(w.min()) < 0:
        raise ValueError(f"weights: expected {n0} finite non-negative numbers")
    return o.contiguous(), (w / w.sum()).to(device)
