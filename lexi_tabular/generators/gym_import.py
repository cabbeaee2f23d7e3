"""Gymnasium toy-text environments (FrozenLake, CliffWalking, Taxi) as ``TabularCMDP``s.

Rewards (``reward_map``) and why the import keeps the environment's optimal policies
---------------------------------------------------------------------------------------
A ``TabularCMDP`` pays rewards in ``[0, r_max]``; CliffWalking (-1 a step, -100 on the cliff)
and Taxi (-1, -10, +20) pay negative ones, so their rewards must be mapped. The only maps
used are positive affine ones, ``r_model = a r_env + b`` with ``a = scale > 0`` and
``b = -scale * shift``, applied to **every step of the infinite-horizon model**: the steps
before the episode ends, and the steps after it, spent in the absorbing state, whose
environment reward is 0 (the episode is over) and whose model reward is therefore
``a * 0 + b = b``.

*Rule (argmax preservation).* If every model step pays ``a r_env + b`` (``a > 0``), with
``r_env = 0`` after termination, then for every policy ``pi``::

    J_model(pi) = E[sum_t gamma^t (a r_env_t + b)] = a J_env(pi) + b / (1 - gamma),

the same increasing affine function of ``J_env`` for every policy. So the map preserves the
order of all policies (not only the argmax), the costs and their thresholds are untouched
(so is the feasible set of every constrained or lexicographic problem), and every optimum of
the model is an optimum of the environment's discounted return. ``gym_return`` inverts it:
``J_env = (J_model - b / (1 - gamma)) / a``.

*Why the absorbing state must pay ``b``.* If it paid ``b' != b`` instead, then with ``T`` the
(random) step at which the episode ends::

    J_model(pi) = a J_env(pi) + b / (1 - gamma) + (b' - b) E[gamma^T] / (1 - gamma),

and ``E[gamma^T]`` depends on the policy: for ``b' < b`` ending later is rewarded, for
``b' > b`` ending sooner. The earlier default paid ``b' = 0`` with ``b = 100/99`` on
CliffWalking: every -1 step became a reward of ~1 and the goal a reward of 0 forever, so
"never reach the goal" was optimal (model ``J_r = 100`` at ``gamma = 0.99``, environment
return -100 instead of -13). A constant shift alone (``a = 1``) is the special case: it is
safe only together with the absorbing state paying the same shift.

Options: ``"auto"`` (default): the identity if every environment reward is ``>= 0``
(FrozenLake: ``a = 1, b = 0``); otherwise ``shift = min(R)``, ``scale = 1 / (max(R) -
min(R))`` with ``R`` the environment's rewards **and 0** (the reward after the end), so that
every model reward, the absorbing state's included, lies in ``[0, 1]``. A tuple
``(shift, scale)``: used as given (``scale > 0``, ``shift <= 0`` so that ``b >= 0``, and
every mapped reward must be ``>= 0``; ``InvalidCMDPError`` otherwise). ``None``: rewards as
they are (negative ones are rejected).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..cmdp import SPARSE_ABOVE, TabularCMDP
from ..errors import InvalidCMDPError
from ..evaluation import evaluate, evaluate_nu

__all__ = ["from_gymnasium", "gym_return", "reward_affine_map"]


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


def reward_affine_map(
    env_rewards: Any, reward_map: str | tuple[float, float] | None = "auto"
) -> tuple[float, float]:
    """``(shift, scale)`` of the map ``r_model = scale * (r_env - shift)`` that
    ``from_gymnasium`` applies to every step, the absorbing state's included (module doc).

    ``env_rewards``: the environment's rewards (any shape). ``"auto"``: ``(0, 1)`` if all
    are ``>= 0``, else ``shift = min(R)``, ``scale = 1 / (max(R) - min(R))`` over
    ``R = env_rewards`` and 0. A tuple is checked (``scale > 0`` and finite, ``shift <= 0``)
    and returned; ``None`` is ``(0, 1)``.
    """
    rews = np.asarray(env_rewards, dtype=np.float64).reshape(-1)
    if reward_map is None:
        return 0.0, 1.0
    if isinstance(reward_map, str):
        if reward_map != "auto":
            raise InvalidCMDPError(
                f"reward_map = {reward_map!r}: expected 'auto', None or (shift, scale)"
            )
        lo = min(float(rews.min(initial=0.0)), 0.0)
        hi = max(float(rews.max(initial=0.0)), 0.0)
        if lo >= 0.0:
            return 0.0, 1.0
        return lo, 1.0 / (hi - lo)
    try:
        shift, scale = (float(x) for x in reward_map)
    except (TypeError, ValueError) as exc:
        raise InvalidCMDPError(
            f"reward_map = {reward_map!r}: expected 'auto', None or (shift, scale)"
        ) from exc
    if not (np.isfinite(scale) and scale > 0):
        raise InvalidCMDPError(f"reward_map: scale = {scale!r} must be finite and > 0")
    if not (np.isfinite(shift) and shift <= 0):
        raise InvalidCMDPError(
            f"reward_map: shift = {shift!r} must be finite and <= 0: the absorbing state "
            f"pays scale * (0 - shift), which must be >= 0 (module doc)"
        )
    return shift, scale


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
    ``terminated`` goes there instead of to ``s2``; it is absorbing, costs 0, and is the only
    ``terminal`` state (so the model is infinite-horizon discounted, like every
    ``TabularCMDP``). Duplicate outcomes are summed. Signals are expected values over the
    outcomes of ``(s, a)``.

    Rewards (``reward_map``, module doc): a positive affine map ``scale * (r_env - shift)``
    applied to every step, the absorbing state's included (it pays ``-scale * shift``, the
    image of the environment's 0 after the end). It changes no policy's rank:
    ``J_model = scale * J_env - scale * shift / (1 - gamma)`` for every policy, so the
    model's optima, constrained and lexicographic ones included, are the environment's.
    ``"auto"`` is the identity for non-negative rewards and maps into ``[0, 1]``
    otherwise; ``info["reward_map"] = {"shift", "scale"}``; ``gym_return(cmdp, pi)`` gives
    a policy's exact return in the environment's units.

    Costs: ``cost_fn(s, a, s2, reward, terminated)`` returns a float or a sequence of ``K``
    floats for one outcome (``reward`` in the environment's units). The defaults, one cost:
    FrozenLake, entering a hole ``H`` (``"hole"``); CliffWalking, stepping onto the cliff
    (reward -100, ``"cliff"``); Taxi, an illegal pickup or dropoff (reward -10,
    ``"illegal"``); any other environment, ``K = 0``.

    ``kappa``: the cost thresholds; without them (the default) every cost is unconstrained
    (``kappa = inf``; the model's ``repr`` says so) and an optimum ignores the costs: set
    them here or with ``.with_thresholds`` (e.g. ``[0.0]`` forbids the cliff).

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
    shift, scale = reward_affine_map(rews_a, reward_map)
    mapped = scale * (rews_a - shift)
    if (mapped < 0).any():
        k = int(np.argmin(mapped))
        s, a = divmod(int(rows_a[k]), nA)
        given = "None (rewards as they are)" if reward_map is None else f"{reward_map!r}"
        raise InvalidCMDPError(
            f"reward_map = {given}: env P[{s}][{a}] pays {float(rews_a[k])!r}, mapped to "
            f"{float(mapped[k])!r} < 0 (a TabularCMDP's rewards are >= 0); use "
            f"reward_map='auto' or a shift <= the least reward {float(rews_a.min())!r}"
        )
    n_live = nS * nA
    P = sp.csr_matrix((probs_a, (rows_a, np.array(cols))), shape=(n_live, S))
    P = sp.vstack(
        [P, sp.csr_matrix((np.ones(nA), (np.arange(nA), np.full(nA, absorb))), shape=(nA, S))]
    ).tocsr()
    P.sum_duplicates()
    r = np.zeros(S * nA)
    np.add.at(r, rows_a, probs_a * mapped)
    r = r.reshape(S, nA)
    r[absorb] = scale * (0.0 - shift)  # the environment's 0 after the end, mapped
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

    For a model from ``from_gymnasium`` with ``info["reward_map"] = {shift, scale}``, live
    steps pay ``scale * (r_env - shift)`` and the absorbing state pays ``b = r[absorbing]``.
    With ``J_alive`` the value of the signal 1 on the live states (the discounted number of
    steps before the end) and ``J_dead = 1 / (1 - gamma) - J_alive``::

        J_env = (J_r - b J_dead) / scale + shift J_alive,

    which is ``J_r / scale + shift / (1 - gamma)`` for the models ``from_gymnasium`` builds
    (``b = -scale * shift``, module doc) and also inverts a model whose absorbing state
    pays something else.
    """
    rmap = cmdp.info.get("reward_map")
    if rmap is None or "absorbing_state" not in cmdp.info:
        raise ValueError("gym_return: the model has no info['reward_map'] (not from_gymnasium)")
    absorb = int(cmdp.info["absorbing_state"])
    shift, scale = float(rmap["shift"]), float(rmap["scale"])
    J_r = evaluate(cmdp, pi).J_r
    b = float(cmdp.r[absorb].max())
    if shift == 0.0 and b == 0.0:
        return J_r / scale
    alive = np.ones((cmdp.S, cmdp.A))
    alive[absorb] = 0.0
    V_alive, _ = evaluate_nu(cmdp, pi, alive)
    J_alive = float(cmdp.d0 @ V_alive)
    J_dead = 1.0 / (1.0 - cmdp.gamma) - J_alive
    return (J_r - b * J_dead) / scale + shift * J_alive
