"""Policy-evaluation solves for the iterative solvers: ``(I - gamma P_pi) x = b`` and its
transpose, for policies that change a little from one call to the next.

:mod:`lexi_tabular.evaluation` is the reference (one LU or one cold GMRES(60) per call).
Column generation and the KL dual make hundreds of such solves on slowly changing
policies, so here:

* ``P`` is held once as CSR ``(S*A, S)`` (a dense model with more than ``DENSE_STATES``
  states is converted once; up to that, dense LU). ``P_pi`` of a stochastic policy is built
  in O(nnz) from ``P``'s own index arrays (the rows ``s*A .. s*A + A - 1`` of state ``s``
  become one row; repeated column indices are summed by the products), and of a
  deterministic one by selecting rows.
* Sparse solves are BiCGSTAB (5-6x faster than GMRES(60) on garnets at S = 10^4-10^5:
  GMRES pays for orthogonalising 40-50 Krylov vectors), warm-started from a previous
  solution, with the true relative residual ``||b - M x|| <= rtol ||b||`` (rtol 1e-12, as
  evaluation.py) checked after the solve; GMRES, then a sparse LU, are the fallbacks.

Every answer a solver returns is still evaluated by :func:`lexi_tabular.evaluation.evaluate`.
"""

from __future__ import annotations

import weakref

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..cmdp import TabularCMDP

__all__ = ["DENSE_STATES", "SOLVE_RTOL", "Transitions", "PolicySystem", "transitions"]

#: Up to this many states, solves are dense LU factorisations.
DENSE_STATES = 300
#: Relative residual of the Krylov solves (evaluation.py's default).
SOLVE_RTOL = 1e-12


class Transitions:
    """``P`` of one model in the form the solves want, and ``Q = nu + gamma P V``."""

    def __init__(self, cmdp: TabularCMDP):
        self.S, self.A, self.gamma = cmdp.S, cmdp.A, cmdp.gamma
        self.dense = cmdp.S <= DENSE_STATES
        if self.dense:
            P = cmdp.P_dense() if cmdp.is_sparse else np.asarray(cmdp.P)
            self.P = P.reshape(self.S * self.A, self.S)
        else:
            self.P = cmdp.P if cmdp.is_sparse else _dense_to_csr(cmdp.P_flat)
            self._row = np.repeat(np.arange(self.S * self.A), np.diff(self.P.indptr))

    def q(self, nu: np.ndarray, V: np.ndarray) -> np.ndarray:
        """``Q (S, A) = nu + gamma P V`` for ``V (S,)``."""
        return nu + self.gamma * np.asarray(self.P @ V).reshape(self.S, self.A)

    def system(self, pi: np.ndarray | None = None, actions: np.ndarray | None = None):
        """The :class:`PolicySystem` of a stochastic ``pi (S, A)`` or of ``actions (S,)``."""
        S, A = self.S, self.A
        if actions is not None:
            rows = np.arange(S) * A + actions
            P_pi = self.P[rows]
        elif self.dense:
            P_pi = np.einsum("sa,sat->st", pi, self.P.reshape(S, A, S))
        else:
            data = self.P.data * pi.reshape(-1)[self._row]
            P_pi = sp.csr_matrix((data, self.P.indices, self.P.indptr[::A]), shape=(S, S))
        return PolicySystem(self.gamma, P_pi)


def _dense_to_csr(P: np.ndarray) -> sp.csr_matrix:
    """A dense ``(n, S)`` matrix as CSR (3x faster than ``scipy.sparse.csr_matrix(P)``)."""
    n, S = P.shape
    flat = np.flatnonzero(P.reshape(-1) != 0)
    indptr = np.searchsorted(flat, np.arange(n + 1) * S)
    return sp.csr_matrix((P.reshape(-1)[flat], (flat % S).astype(np.int32), indptr), shape=(n, S))


def transitions(cmdp: TabularCMDP) -> Transitions:
    """The :class:`Transitions` of ``cmdp``, built once per model (held while it lives)."""
    out = _CACHE.get(cmdp)
    if out is None:
        out = _CACHE[cmdp] = Transitions(cmdp)
    return out


_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


class PolicySystem:
    """``M = I - gamma P_pi`` of one policy: :meth:`solve` ``M x = b`` or ``M^T x = b``."""

    def __init__(self, gamma: float, P_pi):
        self.gamma = gamma
        self.P_pi = P_pi
        S = P_pi.shape[0]
        self.lu = None
        self._splu = None
        if not sp.issparse(P_pi):
            self.lu = sla.lu_factor(np.eye(S) - gamma * P_pi, check_finite=False)
            return
        PT = P_pi.T
        self._ops = {
            False: spla.LinearOperator((S, S), matvec=lambda v: v - gamma * (P_pi @ v)),
            True: spla.LinearOperator((S, S), matvec=lambda v: v - gamma * (PT @ v)),
        }

    def solve(
        self, b: np.ndarray, *, transpose: bool = False, x0: np.ndarray | None = None
    ) -> np.ndarray:
        """``x`` with ``M x = b`` (``M^T x = b`` if ``transpose``), from ``x0`` if given."""
        b = np.asarray(b, dtype=np.float64)
        if self.lu is not None:
            return sla.lu_solve(self.lu, b, trans=1 if transpose else 0, check_finite=False)
        norm_b = float(np.linalg.norm(b))
        if norm_b == 0.0:
            return np.zeros_like(b)
        op = self._ops[transpose]
        bound = SOLVE_RTOL * norm_b
        for method in (spla.bicgstab, spla.gmres):
            kw = dict(restart=60, maxiter=100) if method is spla.gmres else dict(maxiter=2000)
            x, _ = method(op, b, x0=x0, rtol=SOLVE_RTOL, atol=0.0, **kw)
            if np.all(np.isfinite(x)) and np.linalg.norm(b - op @ x) <= 1.5 * bound:
                return x
        # Slowly mixing chain: a direct sparse factorisation.
        if self._splu is None:
            S = self.P_pi.shape[0]
            M = sp.identity(S, format="csc") - self.gamma * sp.csc_matrix(self.P_pi)
            self._splu = spla.splu(M)
        return self._splu.solve(b, trans="T" if transpose else "N")
