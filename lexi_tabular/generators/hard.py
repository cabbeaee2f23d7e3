"""Hard instances of offline-RL lower bounds: ``hard_two_arm`` and ``hard_chain``."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..cmdp import TabularCMDP
from ..evaluation import concentrability
from ..rng import as_rng, seed_of

__all__ = ["hard_two_arm", "hard_chain"]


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
        "seed": seed_of(rng),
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
        "seed": seed_of(rng),
        "lock": lock,
        "behaviour_policy": pi_b,
        "comparator_policy": pi_star,
        "lower_bound": "combination lock; errors compound over the chain",
    }
    names = [f"chain{i}" for i in range(n)] + ["goal", "trap"]
    return model.replace(state_names=names, info=info)
