"""One-knob families: models that differ in one quantity only (``gamma``, ``K`` or ``S``)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ..cmdp import TabularCMDP
from ..rng import as_rng, seed_of
from .garnet import garnet

__all__ = ["horizon_family", "cost_count_family", "state_count_family"]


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
            seed_of(rng),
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
        info = _with_info(base, "cost_count_family", "K", K, {"Ks": Ks}, seed_of(rng))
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
            seed_of(rng),
        )
        out.append(m.replace(info=info))
    return out
