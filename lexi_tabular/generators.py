"""Families of CMDPs. Each takes an ``rng`` (a ``numpy.random.Generator`` or a seed) and
records its parameters in ``cmdp.info`` (``generator``, ``params``, ``seed`` when an integer
seed was given) so datasets and reports can say where they came from.

Families (DESIGN.md, "The layout"):

- ``garnet``: random sparse CMDPs, the standard offline-RL testbed.
- ``hazard_gridworld`` (+ ``render_gridworld``): walls, a terminal goal, hazard cells (cost 0)
  and a proximity-to-hazard cost (cost 1), with slip.
- ``driving_cmdp``: a small driving CMDP with ordered costs crash (cost 0) and speed
  violation (cost 1) and a progress reward: the tabular counterpart of the paper's MetaDrive
  ablation (Section "Ablation", orders Crash -> Speed -> Reward and Speed -> Crash -> Reward).
- one-knob families: ``horizon_family`` (gamma), ``cost_count_family`` (K),
  ``state_count_family`` (S).
- hard instances of offline-RL lower bounds: ``hard_two_arm`` and ``hard_chain``.
- ``from_gymnasium``: a gymnasium toy-text environment (FrozenLake, CliffWalking, Taxi) as a
  ``TabularCMDP``; ``gym_return`` maps an exact return back to the environment's reward units.

Signals are expected per-pair values: a reward or cost paid on a transition
``(s, a, s2)`` enters the model as ``r(s, a) = sum_s2 P(s2|s,a) R(s, a, s2)``; this leaves
every ``J`` unchanged. Episodes that end go to an absorbing state with zero reward and zero
cost, marked in ``cmdp.terminal`` (DESIGN.md, "Episodes that end").
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import scipy.sparse as sp

from .cmdp import TabularCMDP
from .errors import InvalidCMDPError
from .evaluation import check_policy, concentrability, evaluate, evaluate_nu

__all__ = [
    "as_rng",
    "garnet",
    "hazard_gridworld",
    "render_gridworld",
    "DEFAULT_GRID",
    "driving_cmdp",
    "DRIVING_ACTIONS",
    "horizon_family",
    "cost_count_family",
    "state_count_family",
    "hard_two_arm",
    "hard_chain",
    "from_gymnasium",
    "gym_return",
]

#: Above this many states, ``garnet`` builds a sparse ``P`` unless told otherwise.
SPARSE_ABOVE = 2000


def as_rng(rng: Any) -> np.random.Generator:
    """A ``numpy.random.Generator`` from a generator or a seed (never global state)."""
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None:
        raise ValueError("rng: pass a numpy.random.Generator or an integer seed")
    return np.random.default_rng(rng)


def _seed_of(rng: Any) -> int | None:
    """The integer seed behind ``rng`` if one was given (recorded in ``info["seed"]``)."""
    if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool):
        return int(rng)
    return None


def garnet(
    S: int,
    A: int,
    branching: int,
    K: int = 1,
    gamma: float = 0.95,
    *,
    rng: Any,
    sparse: bool | None = None,
    kappa: Any = None,
    d0: str = "uniform",
    reward_density: float = 1.0,
) -> TabularCMDP:
    """A Garnet CMDP: each ``(s, a)`` moves to ``branching`` distinct random next states with
    Dirichlet(1) probabilities; rewards and costs are i.i.d. uniform on [0, 1].

    Args:
        S, A: numbers of states and actions.  branching: next states per pair (<= S).
        K: number of costs.  gamma: discount.  rng: generator or seed.
        sparse: hold ``P`` as CSR ``(S*A, S)``; default when ``S > SPARSE_ABOVE``.
        kappa: thresholds ``(K,)``; default none (``+inf``).
        d0: ``"uniform"`` or ``"single"`` (all mass on state 0).
        reward_density: fraction of pairs with a nonzero reward (the rest get 0).

    Vectorised: ``S = 100_000, A = 10`` builds in about a second.
    """
    if not (1 <= branching <= S):
        raise ValueError(f"branching = {branching}: must lie in [1, S = {S}]")
    if K < 0:
        raise ValueError(f"K = {K}: must be >= 0")
    if not 0.0 <= reward_density <= 1.0:
        raise ValueError(f"reward_density = {reward_density}: must lie in [0, 1]")
    g = as_rng(rng)
    n = S * A
    # Distinct next states per row: sample with replacement, then resolve collisions by
    # a random permutation trick for small S, or by rejection for large S.
    if branching * 4 >= S:
        cols = np.argsort(g.random((n, S)), axis=1)[:, :branching]
    else:
        cols = g.integers(0, S, size=(n, branching))
        for _ in range(100):
            srt = np.sort(cols, axis=1)
            dup = (srt[:, 1:] == srt[:, :-1]).any(axis=1)
            if not dup.any():
                break
            cols[dup] = g.integers(0, S, size=(int(dup.sum()), branching))
    probs = g.dirichlet(np.ones(branching), size=n)
    if sparse is None:
        sparse = S > SPARSE_ABOVE
    rows = np.repeat(np.arange(n), branching)
    P = sp.csr_matrix((probs.ravel(), (rows, cols.ravel())), shape=(n, S))
    if not sparse:
        P = P.toarray().reshape(S, A, S)
    r = g.random((S, A))
    if reward_density < 1.0:
        r = r * (g.random((S, A)) < reward_density)
    c = g.random((K, S, A))
    if d0 == "uniform":
        d0_arr = np.full(S, 1.0 / S)
    elif d0 == "single":
        d0_arr = np.zeros(S)
        d0_arr[0] = 1.0
    else:
        raise ValueError(f"d0 = {d0!r}: expected 'uniform' or 'single'")
    info = {
        "generator": "garnet",
        "params": {
            "S": S,
            "A": A,
            "branching": branching,
            "K": K,
            "gamma": gamma,
            "sparse": bool(sparse),
            "d0": d0,
            "reward_density": reward_density,
        },
        "seed": _seed_of(rng),
    }
    return TabularCMDP(
        P=P, r=r, c=c, gamma=gamma, d0=d0_arr, kappa=kappa, r_bound=1.0, c_bound=1.0, info=info
    )


# ---------------------------------------------------------------------------- gridworld

#: The default hazard gridworld: ``#`` wall, ``.`` free, ``S`` start, ``G`` goal, ``H`` hazard.
#: The short route to the goal runs past the hazards; the long one (the bottom row) is safe.
DEFAULT_GRID = (
    "S..H...",
    ".#.H.#.",
    ".#...#G",
    ".#.H.#.",
    ".......",
)

#: Grid moves, as in gymnasium's CliffWalking: 0 up, 1 right, 2 down, 3 left.
_MOVES = ((-1, 0), (0, 1), (1, 0), (0, -1))
_ARROWS = "^>v<"


def _parse_layout(layout: str | Sequence[str]) -> list[str]:
    rows = layout.strip().splitlines() if isinstance(layout, str) else [str(x) for x in layout]
    rows = [row.strip() for row in rows if row.strip()]
    if not rows:
        raise ValueError("layout: empty")
    width = len(rows[0])
    for i, row in enumerate(rows):
        if len(row) != width:
            raise ValueError(f"layout row {i}: length {len(row)}, expected {width}")
        bad = set(row) - set("#.SGH")
        if bad:
            raise ValueError(f"layout row {i}: unknown cell characters {sorted(bad)}")
    text = "".join(rows)
    if "S" not in text or "G" not in text:
        raise ValueError("layout: needs at least one start 'S' and one goal 'G'")
    return rows


def _random_layout(
    height: int, width: int, n_hazards: int, wall_density: float, g: np.random.Generator
) -> list[str]:
    """A random layout with start top-left, goal bottom-right, and a wall-free path between."""
    if height * width < n_hazards + 2:
        raise ValueError(f"{height}x{width} grid cannot hold {n_hazards} hazards, S and G")
    for _ in range(1000):
        grid = np.full((height, width), ".")
        grid[g.random((height, width)) < wall_density] = "#"
        grid[0, 0], grid[-1, -1] = "S", "G"
        free = [(i, j) for i in range(height) for j in range(width) if grid[i, j] == "."]
        if len(free) < n_hazards:
            continue
        for k in g.choice(len(free), size=n_hazards, replace=False):
            grid[free[k]] = "H"
        # The goal must be reachable from the start through non-wall cells.
        seen, todo = {(0, 0)}, [(0, 0)]
        while todo:
            i, j = todo.pop()
            for di, dj in _MOVES:
                n = (i + di, j + dj)
                if 0 <= n[0] < height and 0 <= n[1] < width and grid[n] != "#" and n not in seen:
                    seen.add(n)
                    todo.append(n)
        if (height - 1, width - 1) in seen:
            return ["".join(row) for row in grid]
    raise ValueError("could not draw a connected random layout; lower wall_density")


def hazard_gridworld(
    layout: str | Sequence[str] | None = None,
    *,
    slip: float = 0.1,
    gamma: float = 0.95,
    goal_reward: float = 1.0,
    proximity_radius: int = 1,
    hazard_terminal: bool = False,
    kappa: Any = None,
    rng: Any = None,
    height: int | None = None,
    width: int | None = None,
    n_hazards: int = 3,
    wall_density: float = 0.15,
) -> TabularCMDP:
    """A hazard gridworld CMDP with two ordered costs.

    States are the non-wall cells in row-major order (``info["cells"]`` gives each one's
    ``(row, col)``). Actions move up, right, down, left (0-3); a move succeeds with
    probability ``1 - slip`` and otherwise goes to one of the two perpendicular directions
    (``slip / 2`` each); moving into a wall or off the grid stays put.

    - Reward: ``goal_reward`` on entering the goal, ``r(s, a) = goal_reward P(G | s, a)``.
      The goal is terminal: absorbing, zero reward and cost, ``terminal[G] = True``.
    - Cost 0 (``"hazard"``): ``Pr(s2 is a hazard cell | s, a)``, one unit per step that ends
      in a hazard. With ``hazard_terminal`` hazards are terminal too (like FrozenLake holes).
    - Cost 1 (``"proximity"``): ``Pr(s2 is within Manhattan distance proximity_radius of a
      hazard | s, a)`` (hazard cells included, so cost 1 >= cost 0 pair by pair).

    Args:
        layout: rows of ``#`` wall, ``.`` free, ``S`` start, ``G`` goal, ``H`` hazard; default
            ``DEFAULT_GRID``. With ``height`` and ``width`` a random connected layout is drawn
            from ``rng`` instead (start top-left, goal bottom-right, ``n_hazards`` hazards).
        slip: probability in [0, 1] that the move goes sideways.
        gamma, kappa: discount and thresholds (2,).
        rng: generator or seed; needed only for a random layout.

    ``d0`` is uniform over the start cells.
    """
    if not 0.0 <= slip <= 1.0:
        raise ValueError(f"slip = {slip}: must lie in [0, 1]")
    if goal_reward <= 0:
        raise ValueError(f"goal_reward = {goal_reward}: must be > 0")
    if proximity_radius < 0:
        raise ValueError(f"proximity_radius = {proximity_radius}: must be >= 0")
    if height is not None or width is not None:
        if height is None or width is None:
            raise ValueError("a random layout needs both height and width")
        if layout is not None:
            raise ValueError("pass either layout or (height, width), not both")
        rows = _random_layout(
            int(height), int(width), int(n_hazards), float(wall_density), as_rng(rng)
        )
    else:
        rows = _parse_layout(DEFAULT_GRID if layout is None else layout)
    H, W = len(rows), len(rows[0])
    cells = [(i, j) for i in range(H) for j in range(W) if rows[i][j] != "#"]
    index = {cell: k for k, cell in enumerate(cells)}
    S, A = len(cells), 4
    kind = np.array([rows[i][j] for i, j in cells])
    hazard = kind == "H"
    goal = kind == "G"
    terminal = goal | (hazard & hazard_terminal)
    hz = np.array([cells[k] for k in np.flatnonzero(hazard)]).reshape(-1, 2)
    pos = np.array(cells)
    if hz.shape[0]:
        dist = np.abs(pos[:, None, :] - hz[None, :, :]).sum(axis=2).min(axis=1)
        near = dist <= proximity_radius
    else:
        near = np.zeros(S, dtype=bool)

    def step(cell: tuple[int, int], move: int) -> int:
        n = (cell[0] + _MOVES[move][0], cell[1] + _MOVES[move][1])
        return index.get(n, index[cell])

    P = np.zeros((S, A, S))
    for k, cell in enumerate(cells):
        if terminal[k]:
            P[k, :, k] = 1.0
            continue
        for a in range(A):
            P[k, a, step(cell, a)] += 1.0 - slip
            for side in ((a - 1) % 4, (a + 1) % 4):
                P[k, a, step(cell, side)] += slip / 2.0
    live = ~terminal
    r = goal_reward * np.einsum("sat,t->sa", P, goal.astype(float)) * live[:, None]
    c = np.stack(
        [np.einsum("sat,t->sa", P, m.astype(float)) * live[:, None] for m in (hazard, near)]
    )
    start = kind == "S"
    d0 = start / start.sum()
    names = [f"({i},{j}){rows[i][j] if rows[i][j] != '.' else ''}" for i, j in cells]
    info = {
        "generator": "hazard_gridworld",
        "params": {
            "layout": rows,
            "slip": slip,
            "gamma": gamma,
            "goal_reward": goal_reward,
            "proximity_radius": proximity_radius,
            "hazard_terminal": hazard_terminal,
            "height": height,
            "width": width,
            "n_hazards": n_hazards,
            "wall_density": wall_density,
        },
        "seed": _seed_of(rng),
        "cells": cells,
    }
    return TabularCMDP(
        P=P,
        r=r,
        c=c,
        gamma=gamma,
        d0=d0,
        kappa=kappa,
        r_bound=goal_reward,
        c_bound=1.0,
        state_names=names,
        action_names=("up", "right", "down", "left"),
        cost_names=("hazard", "proximity"),
        terminal=terminal,
        info=info,
    )


def render_gridworld(cmdp: TabularCMDP, policy: Any = None, state: int | None = None) -> str:
    """A text picture of a ``hazard_gridworld`` model.

    Walls ``#``, goal ``G``, hazards ``H``, start ``S``, free ``.``; with ``policy (S, A)``
    every non-terminal cell shows the arrow of its most likely action (``^ > v <``; a hazard
    or start cell then shows its arrow in lower priority to the letter); ``state`` marks the
    agent's cell with ``@``. Raises ``ValueError`` for a model not built by
    ``hazard_gridworld``.
    """
    if cmdp.info.get("generator") != "hazard_gridworld":
        raise ValueError("render_gridworld: the model was not built by hazard_gridworld")
    rows = [list(row) for row in cmdp.info["params"]["layout"]]
    cells = cmdp.info["cells"]
    if policy is not None:
        pi = check_policy(cmdp, policy, "policy")
        best = np.argmax(pi, axis=1)
        for k, (i, j) in enumerate(cells):
            if rows[i][j] in ".S" and not (cmdp.terminal is not None and cmdp.terminal[k]):
                rows[i][j] = _ARROWS[best[k]]
    if state is not None:
        i, j = cells[int(state)]
        rows[i][j] = "@"
    return "\n".join("".join(row) for row in rows)


# ---------------------------------------------------------------------------- driving

#: Actions of ``driving_cmdp``.
DRIVING_ACTIONS = ("accelerate", "keep", "brake", "change_lane")


def driving_cmdp(
    gap_max: int = 8,
    v_max: int = 3,
    v_limit: int = 1,
    v_traffic: int = 2,
    *,
    p_rear: float = 0.1,
    p_change: float = 0.02,
    gamma: float = 0.95,
    kappa: Any = None,
    rng: Any = None,
) -> TabularCMDP:
    """A small driving CMDP: costs crash (0) and speed violation (1), reward progress.

    The tabular counterpart of the paper's MetaDrive ablation (orders Crash -> Speed ->
    Reward and Speed -> Crash -> Reward). The ego car drives on a two-lane road; the state is
    ``(g, v)``: the gap ``g in {1..gap_max}`` to the obstacle ahead in its lane and its speed
    ``v in {0..v_max}``, plus one absorbing, terminal ``"crashed"`` state (the last one).
    Actions ``DRIVING_ACTIONS``: accelerate (+1), keep, brake (-1), change lane (keep speed).

    Dynamics with ``v2 = clip(v + dv, 0, v_max)``:
    - keep lane: the gap shrinks to ``g - v2``; ``g - v2 <= 0`` is a crash into the obstacle;
    - change lane: a side collision with probability ``p_change``; otherwise the new lane's
      obstacle is at a gap drawn uniformly from ``{ceil(gap_max/2), ..., gap_max}``;
    - following traffic drives at ``v_traffic > v_limit``: a car slower than it is rear-ended
      with probability ``p_rear (v_traffic - v2) / v_traffic`` per step (independently).

    Signals: reward ``v2 / v_max`` (progress); cost 0 ``Pr(crash | s, a)``; cost 1
    ``1[v2 > v_limit]``. The two costs conflict by design: the least crash risk needs the
    traffic's speed (above the limit), and respecting the limit leaves the rear-end risk; so
    for thresholds that cannot both be met (e.g. ``kappa = (0.2, 1.0)`` with the defaults)
    crash-first and speed-first lexicographic orders give different policies and values.
    ``d0``: all mass on ``(gap_max, v_limit)``. ``rng`` is unused (the model is
    deterministic) and accepted for a uniform signature.
    """
    if gap_max < 2 or v_max < 1:
        raise ValueError(f"gap_max = {gap_max} (>= 2), v_max = {v_max} (>= 1) required")
    if not 0 <= v_limit < v_traffic <= v_max:
        raise ValueError(
            f"need 0 <= v_limit ({v_limit}) < v_traffic ({v_traffic}) <= v_max ({v_max})"
        )
    for name, p in (("p_rear", p_rear), ("p_change", p_change)):
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"{name} = {p}: must lie in [0, 1]")
    nv = v_max + 1
    S = gap_max * nv + 1
    crashed = S - 1
    A = len(DRIVING_ACTIONS)

    def sid(g: int, v: int) -> int:
        return (g - 1) * nv + v

    new_gaps = np.arange(-(-gap_max // 2), gap_max + 1)
    P = np.zeros((S, A, S))
    r = np.zeros((S, A))
    c = np.zeros((2, S, A))
    for g in range(1, gap_max + 1):
        for v in range(nv):
            s = sid(g, v)
            for a, dv in enumerate((1, 0, -1, 0)):
                v2 = int(np.clip(v + dv, 0, v_max))
                q_rear = p_rear * max(0, v_traffic - v2) / v_traffic
                if a == 3:
                    ok = (1.0 - p_change) * (1.0 - q_rear)
                    for g2 in new_gaps:
                        P[s, a, sid(int(g2), v2)] += ok / len(new_gaps)
                    p_crash = 1.0 - ok
                elif g - v2 <= 0:
                    p_crash = 1.0
                else:
                    P[s, a, sid(g - v2, v2)] += 1.0 - q_rear
                    p_crash = q_rear
                P[s, a, crashed] += p_crash
                r[s, a] = v2 / v_max
                c[0, s, a] = p_crash
                c[1, s, a] = float(v2 > v_limit)
    P[crashed, :, crashed] = 1.0
    terminal = np.zeros(S, dtype=bool)
    terminal[crashed] = True
    d0 = np.zeros(S)
    d0[sid(gap_max, v_limit)] = 1.0
    names = [f"g={g},v={v}" for g in range(1, gap_max + 1) for v in range(nv)] + ["crashed"]
    info = {
        "generator": "driving_cmdp",
        "params": {
            "gap_max": gap_max,
            "v_max": v_max,
            "v_limit": v_limit,
            "v_traffic": v_traffic,
            "p_rear": p_rear,
            "p_change": p_change,
            "gamma": gamma,
        },
        "seed": _seed_of(rng),
    }
    return TabularCMDP(
        P=P,
        r=r,
        c=c,
        gamma=gamma,
        d0=d0,
        kappa=kappa,
        r_bound=1.0,
        c_bound=1.0,
        state_names=names,
        action_names=DRIVING_ACTIONS,
        cost_names=("crash", "speed"),
        terminal=terminal,
        info=info,
    )


# ---------------------------------------------------------------------------- one-knob families


def _with_info(
    cmdp: TabularCMDP,
    generator: str,
    knob: str,
    value: Any,
    params: dict[str, Any],
    seed: int | None,
) -> dict[str, Any]:
    return {
        "generator": generator,
        "params": {**params, "knob": knob, knob: value},
        "seed": seed,
        "base": dict(cmdp.info),
    }


def horizon_family(
    gammas: Sequence[float],
    base: TabularCMDP | None = None,
    *,
    rng: Any = None,
    **garnet_kwargs: Any,
) -> list[TabularCMDP]:
    """Models that differ only in ``gamma``: the same ``P, r, c, d0, kappa`` (the horizon knob).

    ``base`` is the shared model; without it one ``garnet(rng=rng, **garnet_kwargs)`` is
    drawn (defaults ``S=30, A=4, branching=3, K=1``). ``info["params"]["gamma"]`` is each
    member's value and ``info["base"]`` the base model's info.
    """
    if base is None:
        kw = {"S": 30, "A": 4, "branching": 3, "K": 1, **garnet_kwargs}
        base = garnet(rng=rng, **kw)
    out = []
    for gam in gammas:
        info = _with_info(
            base,
            "horizon_family",
            "gamma",
            float(gam),
            {"gammas": [float(x) for x in gammas]},
            _seed_of(rng),
        )
        out.append(base.replace(gamma=float(gam), info=info))
    return out


def cost_count_family(
    Ks: Sequence[int],
    base: TabularCMDP | None = None,
    *,
    rng: Any = None,
    kappa: Any = None,
    **garnet_kwargs: Any,
) -> list[TabularCMDP]:
    """Nested models that differ only in the number of costs ``K`` (the cost-count knob).

    The model with ``K`` costs has the first ``K`` costs (and thresholds) of one draw with
    ``max(Ks)`` costs: ``P, r, d0, gamma`` are shared. ``base`` (with ``base.K >= max(Ks)``)
    is that draw if given, else ``garnet(K=max(Ks), rng=rng, **garnet_kwargs)``
    (defaults ``S=30, A=4, branching=3``); ``kappa (max(Ks),)`` sets its thresholds.
    """
    Ks = [int(k) for k in Ks]
    if not Ks or min(Ks) < 0:
        raise ValueError(f"Ks = {Ks}: need a non-empty list of counts >= 0")
    Kmax = max(Ks)
    if base is None:
        kw = {"S": 30, "A": 4, "branching": 3, **garnet_kwargs}
        base = garnet(K=Kmax, rng=rng, kappa=kappa, **kw)
    elif base.K < Kmax:
        raise ValueError(f"base has K = {base.K} costs, fewer than max(Ks) = {Kmax}")
    elif kappa is not None:
        base = base.with_thresholds(kappa)
    out = []
    for K in Ks:
        info = _with_info(base, "cost_count_family", "K", K, {"Ks": Ks}, _seed_of(rng))
        out.append(base.reorder_costs(list(range(K))).replace(info=info))
    return out


def state_count_family(
    Ss: Sequence[int],
    *,
    rng: Any,
    generator: Callable[..., TabularCMDP] | None = None,
    **kwargs: Any,
) -> list[TabularCMDP]:
    """Models that differ only in the state count ``S`` (the size knob).

    Every member is ``generator(S, rng=child, **kwargs)`` with the same keyword arguments
    (default ``garnet`` with ``A=4, branching=3, K=1, gamma=0.9``): the generating process
    is the same and only ``S`` changes; ``P, r, c`` are necessarily fresh draws (they have
    another shape). Each ``child`` is an independent stream spawned from ``rng``: the i-th
    child serves ``Ss[i]``, so the same ``(rng, Ss)`` gives the same models.
    """
    gen = garnet if generator is None else generator
    if generator is None:
        kwargs = {"A": 4, "branching": 3, "K": 1, "gamma": 0.9, **kwargs}
    g = as_rng(rng)
    children = g.spawn(len(Ss))
    out = []
    for S, child in zip(Ss, children, strict=True):
        m = gen(int(S), rng=child, **kwargs)
        info = _with_info(
            m,
            "state_count_family",
            "S",
            int(S),
            {
                "Ss": [int(x) for x in Ss],
                "member_generator": gen.__name__,
                **{k: v for k, v in kwargs.items() if np.isscalar(v)},
            },
            _seed_of(rng),
        )
        out.append(m.replace(info=info))
    return out


# ---------------------------------------------------------------------------- hard instances


def hard_two_arm(
    gamma: float = 0.9,
    C_conc: float = 10.0,
    *,
    A: int = 2,
    delta: float | None = None,
    K: int = 1,
    kappa: Any = None,
    rng: Any = None,
) -> TabularCMDP:
    """A rarely covered, near-tie arm whose value is hardest to estimate from ``|D|`` samples.

    Construction: the hard MDP of Azar, Munos and Kappen (2013, "Minimax PAC bounds on the
    sample complexity of reinforcement learning with a generative model"), with the offline
    twist of Rashidinejad et al. (2021, "Bridging offline RL and imitation learning: a tale
    of pessimism"), whose lower bound ``sqrt(C* / ((1 - gamma)^3 N))`` uses it: the
    behaviour policy puts only ``1 / C_conc`` of its mass on the optimal arm.

    States: ``x0`` (start, 0), one state ``y_a`` per arm (``1..A``), an absorbing terminal
    ``z`` (last). In ``x0`` action ``a`` goes to ``y_a`` (reward 0). In ``y_a`` (every
    action alike) the chain stays with probability ``p_a`` and falls to ``z`` otherwise,
    paying reward 1 and every cost 1 per step: the costs mirror the reward, so ``J_c`` of the
    comparator is as hard to estimate as its ``J_r``. ``p = (4 gamma - 1) / (3 gamma)`` for
    arms ``1..A-1`` and ``p + delta`` for arm 0, the optimal one (default ``delta = (1-p)/2``;
    a small ``delta`` is the near tie). Then ``1 - gamma p = 4 (1 - gamma) / 3``, ``V(y_a) =
    1 / (1 - gamma p_a)`` has slope ``gamma / (1 - gamma p)^2 ~ (1 - gamma)^-2`` in ``p_a``,
    and an estimate of ``p_a`` from ``n`` samples errs by ``sqrt(p (1 - p) / n) ~
    sqrt((1 - gamma) / n)``: the value error is ``~ (1 - gamma)^-1.5 n^-1/2``. With
    ``n ~ |D| / C_conc`` samples of the optimal arm this is ``C^(1/2) (1 - gamma)^-1.5
    |D|^-1/2``, the largest error any estimator must make, against which an upper bound
    ``C^(1/2) (1 - gamma)^-p |D|^-1/2`` (the paper's theorem_1 / theorem_2 have ``p = 2``)
    is tested for its ``C`` and ``|D|`` exponents and for its slack in the horizon.

    Knob ``C_conc >= 1``: ``info["behaviour_policy"]`` plays arm 0 with probability
    ``1 / C_conc`` (the rest spread evenly) and acts uniformly elsewhere;
    ``info["comparator_policy"]`` plays arm 0 and acts uniformly elsewhere; their
    concentrability (assumption_1) is exactly ``C_conc``.
    """
    if not 0.25 < gamma < 1.0:
        raise ValueError(f"gamma = {gamma}: the construction needs 1/4 < gamma < 1")
    if A < 2:
        raise ValueError(f"A = {A}: needs at least two arms")
    if not C_conc >= 1.0:
        raise ValueError(f"C_conc = {C_conc}: concentrability is >= 1")
    p = (4.0 * gamma - 1.0) / (3.0 * gamma)
    if delta is None:
        delta = (1.0 - p) / 2.0
    if not 0.0 <= p + delta <= 1.0:
        raise ValueError(f"delta = {delta}: p + delta = {p + delta} is not a probability")
    S = A + 2
    z = S - 1
    P = np.zeros((S, A, S))
    r = np.zeros((S, A))
    persist = np.full(A, p)
    persist[0] = p + delta
    for a in range(A):
        P[0, a, 1 + a] = 1.0
        P[1 + a, :, 1 + a] = persist[a]
        P[1 + a, :, z] += 1.0 - persist[a]
        r[1 + a, :] = 1.0
    P[z, :, z] = 1.0
    c = np.repeat(r[None], K, axis=0)
    terminal = np.zeros(S, dtype=bool)
    terminal[z] = True
    d0 = np.zeros(S)
    d0[0] = 1.0
    pi_b = np.full((S, A), 1.0 / A)
    pi_b[0] = (1.0 - 1.0 / C_conc) / (A - 1)
    pi_b[0, 0] = 1.0 / C_conc
    pi_star = np.full((S, A), 1.0 / A)
    pi_star[0] = 0.0
    pi_star[0, 0] = 1.0
    pi_b.setflags(write=False)
    pi_star.setflags(write=False)
    info = {
        "generator": "hard_two_arm",
        "params": {"gamma": gamma, "C_conc": C_conc, "A": A, "delta": delta, "K": K, "p": p},
        "seed": _seed_of(rng),
        "behaviour_policy": pi_b,
        "comparator_policy": pi_star,
        "lower_bound": "Azar et al. 2013; Rashidinejad et al. 2021: "
        "error ~ sqrt(C / ((1-gamma)^3 |D|))",
    }
    names = ["x0"] + [f"y{a}" for a in range(A)] + ["z"]
    return TabularCMDP(
        P=P,
        r=r,
        c=c,
        gamma=gamma,
        d0=d0,
        kappa=kappa,
        r_bound=1.0,
        c_bound=1.0,
        state_names=names,
        terminal=terminal,
        info=info,
    )


def _lock_policy(n: int, A: int, lock: np.ndarray, q: float) -> np.ndarray:
    S = n + 2
    pi = np.full((S, A), 1.0 / A)
    if A > 1:
        pi[:n] = (1.0 - q) / (A - 1)
    pi[np.arange(n), lock] = q
    return pi


def hard_chain(
    n: int | None = None,
    gamma: float = 0.9,
    C_conc: float = 10.0,
    *,
    A: int = 2,
    p_forward: float = 0.8,
    K: int = 1,
    kappa: Any = None,
    rng: Any,
) -> TabularCMDP:
    """A combination lock: a chain whose per-step value errors compound over ``1/(1-gamma)``.

    Construction: the combination lock (a chain in which one secret action per state
    advances and every other action falls into a trap), used in exploration and offline-RL
    lower bounds (e.g. Kakade 2003, thesis; the long-chain instances behind the horizon
    factors of Rashidinejad et al. 2021 and Xie et al. 2021, "Policy finetuning") to make
    the data thin exactly where the comparator goes and the error of every link add up.

    States ``0..n-1`` (the chain, start 0), ``n`` the goal, ``n+1`` the trap (terminal).
    In chain state ``i`` the lock action ``lock[i]`` (drawn from ``rng``) advances with
    probability ``p_forward`` and stays otherwise; every other action goes to the trap. The
    goal pays reward 1 per step forever; each step in the trap pays every cost 1 (then it
    ends); ``n`` defaults to ``ceil(1/(1-gamma))``, the effective horizon.

    Why it stresses ``C^(1/2) (1 - gamma)^-p |D|^-1/2``: the comparator (always the lock
    action) reaches the goal only through all ``n`` links; ``V(0)`` depends on the product of
    the ``n`` estimated advance probabilities, so their errors add over the chain while the
    behaviour's data thin out geometrically along it (its concentrability grows like
    ``q^-n``), and the reward, collected after ``~ n / p_forward`` steps, carries the factor
    ``1 / (1 - gamma)``.

    Knob ``C_conc >= 1``: ``info["behaviour_policy"]`` plays the lock action with the
    probability ``q`` (found by bisection, recorded in ``info["params"]["q"]``) that makes its
    concentrability (assumption_1) against ``info["comparator_policy"]`` equal ``C_conc``
    (to 1e-9 relative); both act uniformly at the goal and the trap.
    """
    if n is None:
        n = int(np.ceil(1.0 / (1.0 - gamma) - 1e-9))  # 1/(1-0.9) is 10.000000000000002
    if n < 1 or A < 2:
        raise ValueError(f"n = {n} (>= 1) and A = {A} (>= 2) required")
    if not 0.0 < p_forward <= 1.0:
        raise ValueError(f"p_forward = {p_forward}: must lie in (0, 1]")
    if not C_conc >= 1.0:
        raise ValueError(f"C_conc = {C_conc}: concentrability is >= 1")
    g = as_rng(rng)
    lock = g.integers(0, A, size=n)
    S = n + 2
    goal, trap = n, n + 1
    P = np.zeros((S, A, S))
    P[:n, :, trap] = 1.0
    idx = np.arange(n)
    P[idx, lock, trap] = 0.0
    P[idx, lock, idx + 1] = p_forward
    P[idx, lock, idx] += 1.0 - p_forward
    P[goal, :, goal] = 1.0
    P[trap, :, trap] = 1.0
    r = np.zeros((S, A))
    r[goal] = 1.0
    c = np.zeros((K, S, A))
    c[:, :n] = P[None, :n, :, trap]  # expected cost of falling into the trap
    terminal = np.zeros(S, dtype=bool)
    terminal[trap] = True
    d0 = np.zeros(S)
    d0[0] = 1.0
    model = TabularCMDP(
        P=P, r=r, c=c, gamma=gamma, d0=d0, kappa=kappa, r_bound=1.0, c_bound=1.0, terminal=terminal
    )
    pi_star = _lock_policy(n, A, lock, 1.0)

    def conc(q: float) -> float:
        return concentrability(model, pi_star, _lock_policy(n, A, lock, q))

    if C_conc == 1.0:
        q = 1.0
    else:
        lo, hi = 1e-12, 1.0  # conc(lo) is huge, conc(1) = 1; conc decreases in q
        if conc(lo) < C_conc:
            raise ValueError(f"C_conc = {C_conc}: beyond what this chain reaches")
        for _ in range(200):
            mid = np.sqrt(lo * hi) if hi / lo > 4 else 0.5 * (lo + hi)
            if conc(mid) > C_conc:
                lo = mid
            else:
                hi = mid
            if hi - lo <= 1e-12 * hi:
                break
        q = hi
    pi_b = _lock_policy(n, A, lock, q)
    for arr in (pi_b, pi_star, lock):
        arr.setflags(write=False)
    info = {
        "generator": "hard_chain",
        "params": {
            "n": n,
            "gamma": gamma,
            "C_conc": C_conc,
            "A": A,
            "p_forward": p_forward,
            "K": K,
            "q": q,
        },
        "seed": _seed_of(rng),
        "lock": lock,
        "behaviour_policy": pi_b,
        "comparator_policy": pi_star,
        "lower_bound": "combination lock; errors compound over the chain",
    }
    names = [f"chain{i}" for i in range(n)] + ["goal", "trap"]
    return model.replace(state_names=names, info=info)


# ---------------------------------------------------------------------------- gymnasium import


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
    and is the only ``terminal`` state (DESIGN.md, "Episodes that end"). Duplicate
    outcomes are summed. Signals are expected values over the outcomes of ``(s, a)``.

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
