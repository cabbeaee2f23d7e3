"""Gymnasium toy-text environments (FrozenLake, CliffWalking, Taxi) as ``TabularCMDP``s."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..cmdp import SPARSE_ABOVE, TabularCMDP
from ..errors import InvalidCMDPError
from ..evaluation import evaluate, evaluate_nu

__all__ = ["from_gymnasium", "gym_return"]


def _default_cost_fn(u: Any) -> tuple[Callable[..., Any] | None, tuple[str, ...], str]:
    """The documented default costs of ``from_gymnasium`` for a toy-text env ``u``."""
    name = type(u).__name__
    if name == "FrozenLakeEnv":
        holes = np.asarray(u.desc).reshape(-1) == b"H"
        return (lambda s, a, s2, rew, term: float(holes[s2])), ("hole",), "enter a hole 'H'"
    if name == "CliffWalkingEnv":
        return (lambda s, a, s2, rew, term: float(rew == -100)), ("cliff",), "reward -100"
    if name == "TaxiEnv":
        return (
            (lambda s, a, s2, rew, term: float(rew == -10)),
            ("illegal",),
            "reward -10 (illegal pickup/dropoff)",
        )
    return None, (), "none"


_ACTION_NAMES = {
    "FrozenLakeEnv": ("left", "down", "right", "up"),
    "CliffWalkingEnv": ("up", "right", "down", "left"),
    "TaxiEnv": ("south", "north", "east", "west", "pickup", "dropoff"),
}


def from_gymnasium(
    env: Any,
    cost_fn: Callable[[int, int, int, float, bool], Any] | None = None,
    *,
    gamma: float = 0.99,
    reward_map: str | tuple[float, float] | None = "auto",
    kappa: Any = None,
    cost_names: Sequence[str] | None = None,
    sparse: bool | None = None,
) -> TabularCMDP:
    """A gymnasium toy-text environment exposing ``env.unwrapped.P`` as a ``TabularCMDP``.

    ``P[s][a]`` is gymnasium's list of ``(prob, s2, reward, terminated)``. The model has one
    more state, the last (``info["absorbing_state"]``): every transition with
    ``terminated`` goes there instead of to ``s2``; it is absorbing with zero reward and cost
    and is the only ``terminal`` state (so the model is infinite-horizon discounted, like
    every ``TabularCMDP``). Duplicate outcomes are summed. Signals are expected values over
    the outcomes of ``(s, a)``.

    Rewards (``reward_map``): ``"auto"`` keeps non-negative rewards as they are and otherwise
    maps them affinely into ``[0, 1]``: ``r_model = scale (r_env - shift)`` with
    ``shift = min r_env``, ``scale = 1 / (max r_env - min r_env)`` (over all transitions); a
    tuple ``(shift, scale)`` is used as given; ``None`` keeps rewards (negative ones are then
    rejected by validation). The map is ``info["reward_map"] = {"shift", "scale"}``; since
    the absorbing state pays 0, not ``-scale * shift``, the environment's return is
    ``J_env = J_model / scale + shift * J_alive`` with ``J_alive`` the discounted number of
    steps before absorption: ``gym_return(cmdp, pi)`` computes it exactly.

    Costs: ``cost_fn(s, a, s2, reward, terminated)`` returns a float or a sequence of ``K``
    floats for one outcome (``reward`` in the environment's units). The defaults, one cost:
    FrozenLake, entering a hole ``H`` (``"hole"``); CliffWalking, stepping onto the cliff
    (reward -100, ``"cliff"``); Taxi, an illegal pickup or dropoff (reward -10,
    ``"illegal"``); any other environment, ``K = 0``.

    ``d0`` is ``env.unwrapped.initial_state_distrib`` (0 on the absorbing state). Taxi with
    ``fickle_passenger=True`` changes the state outside ``P`` and is rejected.
    """
    u = env.unwrapped
    table = getattr(u, "P", None)
    if not isinstance(table, dict):
        raise ValueError(f"{type(u).__name__}: no transition table env.unwrapped.P")
    if getattr(u, "fickle_passenger", False):
        raise ValueError("Taxi with fickle_passenger=True has dynamics outside P")
    nS, nA = int(u.observation_space.n), int(u.action_space.n)
    if cost_fn is None:
        cost_fn, default_names, cost_source = _default_cost_fn(u)
        cost_names = default_names if cost_names is None else cost_names
    else:
        cost_source = "cost_fn"
    absorb = nS
    S = nS + 1
    rows, cols, probs, rews, costs = [], [], [], [], []
    for s in range(nS):
        for a in range(nA):
            outcomes = table[s][a]
            if not outcomes:
                raise InvalidCMDPError(f"env P[{s}][{a}]: no outcomes")
            for prob, s2, rew, term in outcomes:
                rows.append(s * nA + a)
                cols.append(absorb if term else int(s2))
                probs.append(float(prob))
                rews.append(float(rew))
                if cost_fn is not None:
                    costs.append(
                        np.atleast_1d(
                            np.asarray(
                                cost_fn(s, a, int(s2), float(rew), bool(term)), dtype=np.float64
                            )
                        )
                    )
    rows_a, probs_a, rews_a = np.array(rows), np.array(probs), np.array(rews)
    if reward_map == "auto":
        lo, hi = float(rews_a.min()), float(rews_a.max())
        shift, scale = (0.0, 1.0) if lo >= 0 else (lo, 1.0 / (hi - lo) if hi > lo else 1.0)
    elif reward_map is None:
        shift, scale = 0.0, 1.0
    else:
        shift, scale = (float(x) for x in reward_map)
        if not scale > 0:
            raise ValueError(f"reward_map scale = {scale}: must be > 0")
    n_live = nS * nA
    P = sp.csr_matrix((probs_a, (rows_a, np.array(cols))), shape=(n_live, S))
    P = sp.vstack(
        [P, sp.csr_matrix((np.ones(nA), (np.arange(nA), np.full(nA, absorb))), shape=(nA, S))]
    ).tocsr()
    P.sum_duplicates()
    r = np.zeros(S * nA)
    np.add.at(r, rows_a, probs_a * scale * (rews_a - shift))
    r = np.clip(r.reshape(S, nA), 0.0, None)  # clip rounding below 0
    if costs:
        K = {x.shape[0] for x in costs}
        if len(K) != 1:
            raise ValueError(f"cost_fn: returned different numbers of costs {sorted(K)}")
        K = K.pop()
        cmat = np.zeros((S * nA, K))
        np.add.at(cmat, rows_a, probs_a[:, None] * np.stack(costs))
        c = cmat.reshape(S, nA, K).transpose(2, 0, 1)
    else:
        K = 0
        c = np.zeros((0, S, nA))
    if sparse is None:
        sparse = S > SPARSE_ABOVE
    if not sparse:
        P = P.toarray().reshape(S, nA, S)
    d0 = np.append(np.asarray(u.initial_state_distrib, dtype=np.float64), 0.0)
    terminal = np.zeros(S, dtype=bool)
    terminal[absorb] = True
    name = type(u).__name__
    spec = getattr(env, "spec", None)
    info = {
        "generator": "from_gymnasium",
        "params": {
            "env_id": getattr(spec, "id", None),
            "env_class": name,
            "gamma": gamma,
            "cost_source": cost_source,
            "spec_kwargs": dict(getattr(spec, "kwargs", {}) or {}),
        },
        "seed": None,
        "reward_map": {"shift": shift, "scale": scale},
        "absorbing_state": absorb,
    }
    action_names = _ACTION_NAMES.get(name) if nA == len(_ACTION_NAMES.get(name, ())) else None
    return TabularCMDP(
        P=P,
        r=r,
        c=c,
        gamma=gamma,
        d0=d0,
        kappa=kappa,
        state_names=[str(s) for s in range(nS)] + ["absorbing"],
        action_names=action_names,
        cost_names=None if K == 0 else cost_names,
        terminal=terminal,
        info=info,
    )


def gym_return(cmdp: TabularCMDP, pi: Any) -> float:
    """The exact discounted return of ``pi`` in the environment's own reward units.

    For a model from ``from_gymnasium`` with ``info["reward_map"] = {shift, scale}``:
    ``J_env = J_r / scale + shift * J_alive``, where ``J_alive`` is the value of the signal
    ``1`` on every non-absorbing state (the discounted number of steps the episode lasts).
    """
    rmap = cmdp.info.get("reward_map")
    if rmap is None:
        raise ValueError("gym_return: the model has no info['reward_map'] (not from_gymnasium)")
    J_r = evaluate(cmdp, pi).J_r
    if rmap["shift"] == 0.0:
        return J_r / rmap["scale"]
    alive = np.ones((cmdp.S, cmdp.A))
    alive[cmdp.info["absorbing_state"]] = 0.0
    V_alive, _ = evaluate_nu(cmdp, pi, alive)
    return J_r / rmap["scale"] + rmap["shift"] * float(cmdp.d0 @ V_alive)
