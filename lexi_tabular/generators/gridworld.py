"""The hazard gridworld: walls, a terminal goal, hazard cells (cost 0) and a
proximity-to-hazard cost (cost 1), with slip; and its text picture."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..cmdp import TabularCMDP
from ..evaluation import check_policy
from ..rng import as_rng, seed_of

__all__ = ["DEFAULT_GRID", "hazard_gridworld", "render_gridworld"]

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
        "seed": seed_of(rng),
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
