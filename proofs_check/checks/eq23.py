"""The rate and the scale of lemma_1's uniform-convergence display (eq. 23 of the compiled
paper): ``sup_{Q in F} |E(Q) - E_tilde(Q)| <= O(nu_m^2 (VCdim + log 1/rho) / |D|)``.

Measured by simulation on one exact instance, with the double-sampling bias of
``lemma1.uniform_convergence`` taken out (the most favourable reading: the deviation of the
empirical loss from its own |D| -> inf limit). The instance (:func:`fork`): state 0 moves
to state 1 (reward ``nu_m`` forever) with probability ``p`` and to state 2 (reward 0
forever) otherwise; the data law is uniform over the three states (one action each), the
evaluated ``Q`` is ``Q^pi``. There ``Q`` ranges over ``[0, nu_m/(1-gamma)]``, the class's
range, and the per-sample loss at state 0 is ``gamma^2 (V(s') - E V)^2``.

* ``lemma1.eq23_rate``: ``dev(|D|) = |E_tilde_N(Q^pi) - E_tilde_inf(Q^pi)|`` (a lower bound
  on the sup over F, as ``Q^pi`` is in F) against ``|D|``, claimed exponent ``-1``.
* ``lemma1.eq23_scale``: the same at fixed ``|D|`` against ``T = 1/(1-gamma)``, claimed
  exponent ``0`` (the display's scale is ``nu_m^2``, with no horizon).
* :func:`excess_loss_fit`: the objection's quantity (fast rates hold for the *excess loss*
  of the empirical minimiser, not for a uniform deviation): the tabular least-squares
  minimiser ``Q_hat_N`` of frozen targets ``nu + gamma V^pi(s')`` and its excess population
  loss ``E_mu[(Q_hat_N - T^pi Q^pi)^2]`` against ``|D|``.

Exponents, CIs and verdicts: ``proofs_check.rates.fitting.fit_exponent`` (seeds resampled,
the verdict rule of that module, rule v3).
"""

from __future__ import annotations

import functools

import numpy as np

from ..rates.fitting import fit_exponent
from ..settings import profile_name
from .common import Measurement

__all__ = ["fork", "deviation_matrix", "rate_fit", "scale_fit", "excess_loss_fit"]

P_FORK = 0.3
NU_M = 1.0
N_GRID = (100, 300, 1000, 3000, 10_000, 30_000, 100_000)
#: From T = 8 (gamma >= 0.875), where the loss's gamma^2 prefactor is within a factor 1.3 of
#: 1 and the sweep measures the horizon, not the prefactor.
T_GRID = (8.0, 16.0, 32.0, 64.0, 128.0)
N_SCALE = 10_000
GAMMA_RATE = 0.9
#: The measured quantity, as the figures' y axes name it.
DEVIATION = "|E_tilde_N(Q^pi) - E_tilde_inf(Q^pi)|"


def _seeds() -> int:
    return 200 if profile_name() == "thorough" else 40


def fork(gamma: float, p: float = P_FORK, nu_m: float = NU_M) -> dict[str, np.ndarray]:
    """The fork instance: ``P (3, 3)`` (one action), ``nu (3,)``, ``V = V^pi (3,)``, data law
    ``mu (3,)`` uniform."""
    P = np.array([[0.0, p, 1 - p], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    nu = np.array([0.0, nu_m, 0.0])
    V = np.linalg.solve(np.eye(3) - gamma * P, nu)
    return {"P": P, "nu": nu, "V": V, "mu": np.full(3, 1 / 3), "gamma": np.float64(gamma)}


def _sample(inst: dict, N: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    s = rng.choice(3, size=N, p=inst["mu"])
    u = rng.random(N)
    cum = np.cumsum(inst["P"], axis=1)
    s2 = (u[:, None] > cum[s]).sum(axis=1)
    return s, np.minimum(s2, 2)


def _losses(inst: dict, s: np.ndarray, s2: np.ndarray) -> np.ndarray:
    """Per-sample ``(Q^pi(s_i) - nu_i - gamma V^pi(s'_i))^2``."""
    g, V, nu = inst["gamma"], inst["V"], inst["nu"]
    Q = nu + g * inst["P"] @ V
    return (Q[s] - nu[s] - g * V[s2]) ** 2


def _limit(inst: dict) -> float:
    """``E_tilde_inf(Q^pi) = gamma^2 E_mu Var_{s'}[V(s')]``."""
    g, V, P = inst["gamma"], inst["V"], inst["P"]
    var = P @ V**2 - (P @ V) ** 2
    return float(g * g * inst["mu"] @ var)


def deviation_matrix(inst: dict, Ns, seeds: int, seed0: int = 0) -> np.ndarray:
    """``(seeds, len(Ns))``: ``|E_tilde_N(Q^pi) - E_tilde_inf(Q^pi)|``, one independent data
    set per seed (nested over ``N``)."""
    lim = _limit(inst)
    out = np.empty((seeds, len(Ns)))
    for k in range(seeds):
        rng = np.random.default_rng(seed0 + k)
        s, s2 = _sample(inst, max(Ns), rng)
        ell = _losses(inst, s, s2)
        for j, N in enumerate(Ns):
            out[k, j] = abs(ell[:N].mean() - lim)
    return out


@functools.cache
def rate_fit():
    """The ``|D|`` sweep of the deviation (claimed exponent -1)."""
    inst = fork(GAMMA_RATE)
    Y = deviation_matrix(inst, N_GRID, _seeds())
    return fit_exponent(
        N_GRID,
        Y,
        -1.0,
        name="fork, |E_tilde_N - E_tilde_inf| at Q^pi",
        knob="|D|",
        extra={"quantity": DEVIATION},
    )


@functools.cache
def scale_fit():
    """The ``T`` sweep of the deviation at ``|D| = N_SCALE`` (claimed exponent 0)."""
    Y = np.column_stack(
        [
            deviation_matrix(fork(1 - 1 / T), (N_SCALE,), _seeds(), 1000 * (i + 1))[:, 0]
            for i, T in enumerate(T_GRID)
        ]
    )
    return fit_exponent(
        T_GRID,
        Y,
        0.0,
        name=f"fork, deviation at |D| = {N_SCALE}",
        knob="T = 1/(1-gamma)",
        extra={"quantity": DEVIATION},
    )


@functools.cache
def excess_loss_fit():
    """The ``|D|`` sweep of the excess population loss of the tabular least-squares
    minimiser of frozen targets (claimed exponent -1; the objection's reading)."""
    inst = fork(GAMMA_RATE)
    g, V, nu, P, mu = inst["gamma"], inst["V"], inst["nu"], inst["P"], inst["mu"]
    TQ = nu + g * P @ V
    Y = np.empty((_seeds(), len(N_GRID)))
    for k in range(_seeds()):
        rng = np.random.default_rng(5000 + k)
        s, s2 = _sample(inst, max(N_GRID), rng)
        y = nu[s] + g * V[s2]
        for j, N in enumerate(N_GRID):
            cnt = np.bincount(s[:N], minlength=3)
            Qh = np.bincount(s[:N], weights=y[:N], minlength=3) / np.maximum(cnt, 1)
            Y[k, j] = float(mu @ (Qh - TQ) ** 2)
    return fit_exponent(
        N_GRID,
        Y,
        -1.0,
        name="fork, excess loss of the frozen-target minimiser",
        knob="|D|",
        extra={"quantity": "E_mu[(Q_hat_N - T^pi Q^pi)^2]"},
    )


def _measure(f, what: str) -> Measurement:
    fit = f()
    return Measurement(
        fit.verdict,
        f"{fit.figure()} ({fit.reason}; {fit.n_seeds} seeds)",
        f"simulation on the exact fork instance (p = {P_FORK}, nu_m = {NU_M}), {what}",
        {"fit": fit.as_dict()},
    )


def measure_rate() -> Measurement:
    """``lemma1.eq23_rate``: the verdict of :func:`rate_fit`."""
    return _measure(rate_fit, f"gamma = {GAMMA_RATE}, |D| in {list(N_GRID)}")


def measure_scale() -> Measurement:
    """``lemma1.eq23_scale``: the verdict of :func:`scale_fit`."""
    return _measure(scale_fit, f"|D| = {N_SCALE}, T in {list(T_GRID)}")
