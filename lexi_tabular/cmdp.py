"""TabularCMDP: the validated, immutable finite CMDP every other module trusts.

Conventions shared by every module: ``P`` is dense ``(S, A, S)`` or a ``scipy.sparse`` CSR
matrix of shape ``(S*A, S)`` whose row ``s*A + a`` is ``P(. | s, a)`` (large models hold it
sparse: above ``SPARSE_ABOVE`` states, builders default to CSR); ``r`` is ``(S, A)``; ``c`` is
``(K, S, A)`` with cost 0 the most important; returns are unnormalised discounted sums,
``J = <d, nu> / (1 - gamma)``.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

from .errors import InvalidCMDPError

__all__ = ["TabularCMDP", "ROW_SUM_TOL", "SPARSE_ABOVE"]

#: Tolerance on ``|sum_s2 P(s2|s,a) - 1|`` and ``|sum d0 - 1|`` accepted by validation.
#: Rows normalised in float32 (errors of order 1e-7) are rejected, with a hint to
#: renormalise in float64: a row-sum error ``eps`` moves values by up to
#: ``eps / (1 - gamma)^2`` relative (1e-3 at ``gamma = 0.99``, ``eps = 1e-7``), far above the
#: 1e-7 to which exact answers are verified.
ROW_SUM_TOL = 1e-8
#: Row-sum errors up to this size are reported as float32-scale rounding (the hint above).
_FLOAT32_SCALE = 1e-5
#: Above this many states, code that builds a ``P`` (``garnet``, ``from_gymnasium``,
#: ``EmpiricalModel.P_hat``) makes it sparse unless told otherwise.
SPARSE_ABOVE = 2000

_ComplexWarning = getattr(getattr(np, "exceptions", np), "ComplexWarning", Warning)


def _readonly(x: np.ndarray) -> np.ndarray:
    x.setflags(write=False)
    return x


def _float_array(name: str, value: Any) -> np.ndarray:
    """``value`` as a new float64 array, or ``InvalidCMDPError`` (complex input included:
    numpy would drop the imaginary part with only a warning)."""
    if value is None:
        raise InvalidCMDPError(f"{name}: missing (got None)")
    if getattr(getattr(value, "dtype", None), "kind", None) == "c":
        raise InvalidCMDPError(f"{name}: complex values are not allowed")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", _ComplexWarning)
            return np.array(value, dtype=np.float64, copy=True)
    except (TypeError, ValueError, OverflowError, _ComplexWarning) as exc:
        raise InvalidCMDPError(f"{name}: cannot be converted to a float64 array ({exc})") from exc


def _row_sum_hint(err: float, name: str = "P") -> str:
    """What to do about a row of ``name`` (``P`` or ``d0``) summing to ``1 + err``."""
    if abs(err) <= _FLOAT32_SCALE:
        return (
            f"; |sum - 1| = {abs(err):.2g} is float32-scale rounding: renormalise in float64, "
            f"e.g. {name} = np.asarray({name}, dtype=np.float64); "
            f"{name} /= {name}.sum(axis=-1, keepdims=True)"
        )
    return ""


def _finite_array(name: str, value: Any, ndim: int) -> np.ndarray:
    arr = _float_array(name, value)
    if arr.ndim != ndim:
        raise InvalidCMDPError(f"{name}: expected {ndim} dimensions, got shape {arr.shape}")
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise InvalidCMDPError(f"{name}{list(idx)}: value {arr[idx]} is not finite (NaN or inf)")
    return arr


def _check_range(name: str, arr: np.ndarray, upper: float | None) -> None:
    if arr.size == 0:
        return
    if (arr < 0).any():
        idx = tuple(int(i) for i in np.argwhere(arr < 0)[0])
        raise InvalidCMDPError(f"{name}{list(idx)} = {arr[idx]!r}: must be >= 0")
    if upper is not None and (arr > upper).any():
        idx = tuple(int(i) for i in np.argwhere(arr > upper)[0])
        raise InvalidCMDPError(f"{name}{list(idx)} = {arr[idx]!r}: must be <= its bound {upper}")


@dataclass(frozen=True, eq=False, repr=False)
class TabularCMDP:
    """A finite discounted CMDP ``(S, A, P, r, c, gamma, d0)`` with cost thresholds ``kappa``.

    Arrays are stored as read-only float64 copies; validation raises ``InvalidCMDPError``
    naming the array, the index and the rule broken.

    Attributes:
        P: transitions, dense ``(S, A, S)`` or CSR ``(S*A, S)`` (row ``s*A + a``).
        r: reward ``(S, A)`` in ``[0, r_bound]``.
        c: costs ``(K, S, A)`` in ``[0, c_bound]``; ``K = 0`` allowed. Cost 0 has top priority.
        gamma: discount in ``[0, 1)``.
        d0: initial-state distribution ``(S,)``.
        kappa: thresholds ``(K,)`` on ``J_c``; default all ``+inf`` (no constraint).
        r_bound: the paper's ``r_m``; default ``max(r)`` (at least 1e-300 to stay > 0).
        c_bound: the paper's ``c_m`` (one scalar for all costs); default ``max(c)``.
        state_names, action_names, cost_names: optional labels.
        terminal: optional boolean mask ``(S,)`` of absorbing terminal states.
        info: where the model came from (generator name, parameters, seed).
    """

    P: Any
    r: Any
    c: Any
    gamma: float
    d0: Any
    kappa: Any = None
    r_bound: float | None = None
    c_bound: float | None = None
    state_names: Sequence[str] | None = None
    action_names: Sequence[str] | None = None
    cost_names: Sequence[str] | None = None
    terminal: Any = None
    info: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        r = _finite_array("r", self.r, 2)
        S, A = r.shape
        if S < 1 or A < 1:
            raise InvalidCMDPError(
                f"r: needs at least one state and one action, got shape {r.shape}"
            )
        implied, p_shape = self._sizes_of_P(self.P)
        if implied is not None and implied != (S, A):
            raise InvalidCMDPError(
                f"r: expected shape (S, A) = {implied} to match P (shape {p_shape}), got {r.shape}"
            )
        P = self._validate_P(self.P, S, A)
        c = _float_array("c", self.c) if self.c is not None else np.zeros((0, S, A))
        if c.ndim == 2:
            raise InvalidCMDPError(
                f"c: expected shape (K, S, A) = (K, {S}, {A}), got {c.shape}; "
                "wrap a single cost as c[None]"
            )
        c = _finite_array("c", c, 3)
        if c.shape[1:] != (S, A):
            raise InvalidCMDPError(f"c: expected shape (K, {S}, {A}) to match r, got {c.shape}")
        K = c.shape[0]
        try:
            gamma = float(self.gamma)
        except (TypeError, ValueError) as exc:
            raise InvalidCMDPError(f"gamma: not a number ({self.gamma!r})") from exc
        if not (0.0 <= gamma < 1.0):
            raise InvalidCMDPError(f"gamma = {gamma!r}: must lie in [0, 1)")
        d0 = _finite_array("d0", self.d0, 1)
        if d0.shape != (S,):
            raise InvalidCMDPError(f"d0: expected shape ({S},), got {d0.shape}")
        if (d0 < 0).any():
            i = int(np.argmax(d0 < 0))
            raise InvalidCMDPError(f"d0[{i}] = {d0[i]!r}: probabilities must be >= 0")
        if abs(d0.sum() - 1.0) > ROW_SUM_TOL:
            raise InvalidCMDPError(
                f"d0: sums to {float(d0.sum())!r}, not 1 (tolerance ROW_SUM_TOL = {ROW_SUM_TOL}); "
                f"not a distribution{_row_sum_hint(float(d0.sum()) - 1.0, 'd0')}"
            )
        if self.kappa is None:
            kappa = np.full(K, np.inf)
        else:
            kappa = _float_array("kappa", self.kappa).reshape(-1)
            if kappa.shape != (K,):
                raise InvalidCMDPError(
                    f"kappa: expected {K} thresholds (one per cost), got shape {kappa.shape}"
                )
            if np.isnan(kappa).any():
                raise InvalidCMDPError(f"kappa[{int(np.argmax(np.isnan(kappa)))}]: is NaN")
        bounds = {}
        for name in ("r_bound", "c_bound"):
            b = getattr(self, name)
            try:
                bounds[name] = None if b is None else float(b)
            except (TypeError, ValueError) as exc:
                raise InvalidCMDPError(f"{name} = {b!r}: not a number") from exc
        r_bound, c_bound = bounds["r_bound"], bounds["c_bound"]
        for name, b in (("r_bound", r_bound), ("c_bound", c_bound)):
            if b is not None and not (np.isfinite(b) and b > 0):
                raise InvalidCMDPError(f"{name} = {b!r}: must be a finite number > 0")
        _check_range("r", r, r_bound)
        _check_range("c", c, c_bound)
        terminal = None
        if self.terminal is not None:
            terminal = np.array(self.terminal, dtype=bool, copy=True).reshape(-1)
            if terminal.shape != (S,):
                raise InvalidCMDPError(f"terminal: expected shape ({S},), got {terminal.shape}")
            terminal = _readonly(terminal)
        for name, names, n in (
            ("state_names", self.state_names, S),
            ("action_names", self.action_names, A),
            ("cost_names", self.cost_names, K),
        ):
            if names is not None:
                if isinstance(names, (str, bytes)):
                    raise InvalidCMDPError(
                        f"{name}: expected a sequence of {n} names, got a string"
                    )
                try:
                    names = tuple(str(x) for x in names)
                except TypeError as exc:
                    raise InvalidCMDPError(f"{name}: expected a sequence of {n} names") from exc
                if len(names) != n:
                    raise InvalidCMDPError(f"{name}: expected {n} names, got {len(names)}")
                set_(self, name, names)
        set_(self, "P", P)
        set_(self, "r", _readonly(r))
        set_(self, "c", _readonly(c))
        set_(self, "gamma", gamma)
        set_(self, "d0", _readonly(d0))
        set_(self, "kappa", _readonly(kappa))
        set_(self, "r_bound", r_bound)
        set_(self, "c_bound", c_bound)
        set_(self, "terminal", terminal)
        set_(self, "info", dict(self.info))

    @staticmethod
    def _sizes_of_P(P: Any) -> tuple[tuple[int, int] | None, Any]:
        """``((S, A), shape)`` that a well-formed ``P`` implies (dense ``(S, A, S)``, sparse
        ``(S*A, S)``), or ``(None, shape)`` when its shape is itself malformed (then ``P`` is
        the array to report)."""
        if sp.issparse(P):
            n_rows, S = P.shape
            if S >= 1 and n_rows % S == 0 and n_rows >= S:
                return (S, n_rows // S), P.shape
            return None, P.shape
        try:
            shape = np.shape(P)
        except ValueError:  # ragged nested lists
            return None, "ragged"
        if len(shape) == 3 and shape[0] == shape[2] and shape[0] >= 1 and shape[1] >= 1:
            return (shape[0], shape[1]), shape
        return None, shape

    @staticmethod
    def _validate_P(P: Any, S: int, A: int):
        if sp.issparse(P):
            if P.shape != (S * A, S):
                raise InvalidCMDPError(
                    f"P: a sparse P must have shape (S*A, S) = ({S * A}, {S}), got {P.shape}"
                )
            P = sp.csr_matrix(P, dtype=np.float64, copy=True)
            P.sum_duplicates()
            P.eliminate_zeros()
            data = P.data
            if not np.isfinite(data).all():
                k = int(np.argmax(~np.isfinite(data)))
                row = int(np.searchsorted(P.indptr, k, side="right") - 1)
                raise InvalidCMDPError(
                    f"P[s={row // A}, a={row % A}, s2={int(P.indices[k])}]: not finite"
                )
            if (data < 0).any():
                k = int(np.argmax(data < 0))
                row = int(np.searchsorted(P.indptr, k, side="right") - 1)
                raise InvalidCMDPError(
                    f"P[s={row // A}, a={row % A}, s2={int(P.indices[k])}] = {data[k]!r}: "
                    "probabilities must be >= 0"
                )
            sums = np.asarray(P.sum(axis=1)).ravel()
            P.data.setflags(write=False)
            P.indices.setflags(write=False)
            P.indptr.setflags(write=False)
        else:
            P = _finite_array("P", P, 3)
            if P.shape != (S, A, S):
                raise InvalidCMDPError(
                    f"P: expected shape (S, A, S) = ({S}, {A}, {S}) to match r, got {P.shape}"
                )
            if (P < 0).any():
                idx = tuple(int(i) for i in np.argwhere(P < 0)[0])
                raise InvalidCMDPError(
                    f"P[s={idx[0]}, a={idx[1]}, s2={idx[2]}] = {P[idx]!r}: "
                    "probabilities must be >= 0"
                )
            sums = P.sum(axis=2).reshape(-1)
            P = _readonly(P)
        bad = np.abs(sums - 1.0) > ROW_SUM_TOL
        if bad.any():
            row = int(np.argmax(bad))
            raise InvalidCMDPError(
                f"P[s={row // A}, a={row % A}, :]: sums to {float(sums[row])!r}, not 1 "
                f"(tolerance ROW_SUM_TOL = {ROW_SUM_TOL}; {int(bad.sum())} row(s) off)"
                f"{_row_sum_hint(float(sums[row]) - 1.0)}"
            )
        return P

    # ------------------------------------------------------------------ sizes and views
    @property
    def S(self) -> int:
        """Number of states."""
        return self.r.shape[0]

    @property
    def A(self) -> int:
        """Number of actions."""
        return self.r.shape[1]

    @property
    def K(self) -> int:
        """Number of costs."""
        return self.c.shape[0]

    @property
    def is_sparse(self) -> bool:
        """Whether ``P`` is held as a sparse ``(S*A, S)`` matrix."""
        return sp.issparse(self.P)

    @property
    def P_flat(self):
        """``P`` as an ``(S*A, S)`` matrix (a reshaped read-only view, or the CSR matrix)."""
        if self.is_sparse:
            return self.P
        return self.P.reshape(self.S * self.A, self.S)

    def P_dense(self) -> np.ndarray:
        """``P`` as a dense ``(S, A, S)`` array (densifies a sparse model: small models only)."""
        if self.is_sparse:
            return self.P.toarray().reshape(self.S, self.A, self.S)
        return self.P

    @property
    def r_max(self) -> float:
        """The paper's ``r_m``: ``r_bound`` if given, else ``max r`` (0 if all rewards are 0)."""
        return self.r_bound if self.r_bound is not None else float(self.r.max(initial=0.0))

    @property
    def c_max(self) -> float:
        """The paper's ``c_m``: ``c_bound`` if given, else the largest cost (0 if K = 0)."""
        return self.c_bound if self.c_bound is not None else float(self.c.max(initial=0.0))

    @property
    def horizon(self) -> float:
        """The effective horizon ``T = 1 / (1 - gamma)`` of theorem_3."""
        return 1.0 / (1.0 - self.gamma)

    # ------------------------------------------------------------------ derived models
    def replace(self, **changes: Any) -> TabularCMDP:
        """A copy with some fields changed (re-validated)."""
        return dataclasses.replace(self, **changes)

    def with_thresholds(self, kappa: Any) -> TabularCMDP:
        """The same model with cost thresholds ``kappa (K,)``."""
        return self.replace(kappa=kappa)

    def with_gamma(self, gamma: float) -> TabularCMDP:
        """The same model with discount ``gamma``."""
        return self.replace(gamma=gamma)

    def reorder_costs(self, order: Sequence[int]) -> TabularCMDP:
        """Costs (and their thresholds and names) reordered so that ``order[0]`` comes first.

        ``order`` may name a subset of the costs (the rest are dropped); each index once.
        """
        order = [int(j) for j in order]
        for j in order:
            if not 0 <= j < self.K:
                raise InvalidCMDPError(f"order: cost index {j} out of range for K = {self.K}")
        if len(set(order)) != len(order):
            raise InvalidCMDPError(f"order: {order} names a cost twice")
        names = None if self.cost_names is None else [self.cost_names[j] for j in order]
        return self.replace(c=self.c[order], kappa=self.kappa[order], cost_names=names)

    def cost_name(self, j: int) -> str:
        """A label for cost ``j``."""
        return self.cost_names[j] if self.cost_names is not None else f"cost {j}"

    def __repr__(self) -> str:
        if self.is_sparse:
            pdesc = f"sparse, nnz={self.P.nnz}"
        else:
            pdesc = "dense"
        kappa = np.array2string(self.kappa, precision=4, separator=", ")
        if self.K and np.isinf(self.kappa).all():
            kappa += " (unconstrained: no cost threshold; set one with with_thresholds)"
        gen = f", from={self.info['generator']!r}" if "generator" in self.info else ""
        return (
            f"TabularCMDP(S={self.S}, A={self.A}, K={self.K}, gamma={self.gamma:g}, "
            f"P={pdesc}, r_max={self.r_max:g}, c_max={self.c_max:g}, kappa={kappa}{gen})"
        )
