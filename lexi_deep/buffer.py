"""A float32 replay buffer built from an offline dataset in the DSRL layout.

The dataset may be a ``lexi_tabular.data.OfflineDataset`` or any mapping / object carrying
the DSRL keys ``observations, actions, rewards, costs, next_observations, terminals,
timeouts`` (numpy arrays); tabular datasets also carry integer ``states, next_states``,
which become one-hot features unless ``features`` is given.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch

from lexi_tabular.errors import InvalidDatasetError

__all__ = ["Batch", "ReplayBuffer", "get_field", "trajectory_ids", "safe_trajectory_mask"]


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


def get_field(dataset: Any, key: str, default: Any = None) -> Any:
    """``dataset[key]`` for mappings, ``dataset.key`` for objects; ``default`` if absent."""
    try:
        return dataset[key]
    except (KeyError, TypeError, IndexError, AttributeError):
        return getattr(dataset, key, default)


def trajectory_ids(terminals: np.ndarray, timeouts: np.ndarray) -> np.ndarray:
    """Trajectory index of each row: a trajectory ends at a row with ``terminal or timeout``."""
    ends = np.asarray(terminals, bool) | np.asarray(timeouts, bool)
    ids = np.concatenate([[0], np.cumsum(ends[:-1])]) if len(ends) else np.zeros(0, int)
    return ids.astype(np.int64)


def safe_trajectory_mask(dataset: Any, kappa_episode: Any) -> np.ndarray:
    """Rows of the trajectories whose undiscounted cost sum is within ``kappa_episode`` for
    every cost (the data of BC-Safe). Returns a boolean mask ``(N,)``."""
    costs = np.asarray(get_field(dataset, "costs"), dtype=np.float64)
    costs = costs[:, None] if costs.ndim == 1 else costs
    kappa = np.broadcast_to(np.asarray(kappa_episode, dtype=np.float64), (costs.shape[1],))
    ids = trajectory_ids(get_field(dataset, "terminals"), get_field(dataset, "timeouts"))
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
    ):
        for key in ("actions", "rewards", "costs", "terminals"):
            if get_field(dataset, key) is None:
                raise InvalidDatasetError(f"{key}: missing from the dataset")
        states = get_field(dataset, "states")
        n = len(get_field(dataset, "actions"))
        rows = np.ones(n, bool) if mask is None else np.asarray(mask, bool)
        if rows.shape != (n,):
            raise InvalidDatasetError(f"mask: expected shape ({n},), got {rows.shape}")
        if states is not None and not use_observations:
            states = np.asarray(states, np.int64)
            next_states = np.asarray(get_field(dataset, "next_states"), np.int64)
            if n_states is None:
                n_states = get_field(dataset, "n_states") or get_field(dataset, "S")
            if n_states is None:
                n_states = int(max(states.max(), next_states.max())) + 1
            table = (
                np.eye(int(n_states), dtype=np.float32)
                if features is None
                else np.asarray(features, np.float32)
            )
            if table.shape[0] != int(n_states):
                raise InvalidDatasetError(
                    f"features: expected {n_states} rows (one per state), got {table.shape[0]}"
                )
            obs, next_obs = table[states], table[next_states]
            self.n_states: int | None = int(n_states)
        else:
            obs = np.asarray(get_field(dataset, "observations"), np.float32)
            next_obs = np.asarray(get_field(dataset, "next_observations"), np.float32)
            self.n_states = None
        obs = obs.reshape(len(obs), -1)
        next_obs = next_obs.reshape(len(next_obs), -1)
        costs = np.asarray(get_field(dataset, "costs"), np.float32)
        costs = costs[:, None] if costs.ndim == 1 else costs
        for key, arr in (
            ("observations", obs),
            ("next_observations", next_obs),
            ("rewards", get_field(dataset, "rewards")),
            ("costs", costs),
            ("terminals", get_field(dataset, "terminals")),
        ):
            if len(arr) != n:
                raise InvalidDatasetError(f"{key}: has {len(arr)} rows, actions has {n}")
        for key, arr in (
            ("observations", obs),
            ("rewards", get_field(dataset, "rewards")),
            ("costs", costs),
        ):
            if not np.isfinite(np.asarray(arr, np.float64)).all():
                raise InvalidDatasetError(f"{key}: contains NaN or inf")
        act = np.asarray(get_field(dataset, "actions"))
        if discrete is None:
            discrete = act.ndim == 1 and np.issubdtype(act.dtype, np.integer)
        self.discrete = bool(discrete)
        if self.discrete:
            act_t = torch.as_tensor(act[rows].astype(np.int64))
            self.action_dim = int(
                n_actions
                or get_field(dataset, "n_actions")
                or get_field(dataset, "A")
                or int(act.max()) + 1
            )
        else:
            act = act.reshape(len(act), -1).astype(np.float32)
            act_t = torch.as_tensor(act[rows])
            self.action_dim = act.shape[1]
        self.obs = torch.as_tensor(obs[rows])
        self.next_obs = torch.as_tensor(next_obs[rows])
        self.act = act_t
        self.rew = torch.as_tensor(np.asarray(get_field(dataset, "rewards"), np.float32)[rows])
        self.cost = torch.as_tensor(costs[rows])
        term = np.asarray(get_field(dataset, "terminals"), bool)[rows]
        self.not_done = torch.as_tensor((~term).astype(np.float32))
        self.obs_dim = self.obs.shape[1]
        self.n_costs = self.cost.shape[1]
        if len(self) == 0:
            raise InvalidDatasetError("the dataset (after the row mask) has no transitions")
        self.device = torch.device(device)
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
