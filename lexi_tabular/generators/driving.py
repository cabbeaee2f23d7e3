"""A small driving CMDP with ordered costs crash (0) and speed violation (1)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..cmdp import TabularCMDP
from ..rng import seed_of

__all__ = ["DRIVING_ACTIONS", "driving_cmdp"]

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

    The tabular counterpart of the paper's MetaDrive ablation (``fig:lexi_multi_cost``,
    orders Crash -> Speed -> Reward and Speed -> Crash -> Reward). The ego car drives on a
    two-lane road; the state is ``(g, v)``: the gap ``g in {1..gap_max}`` to the obstacle
    ahead in its lane and its speed ``v in {0..v_max}``, plus one absorbing, terminal
    ``"crashed"`` state (the last one).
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
        "seed": seed_of(rng),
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
