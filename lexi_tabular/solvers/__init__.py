"""Exact optima of a TabularCMDP as convex programs over occupancy measures.

The programs (all in the project's units: ``J = <d, nu> / (1 - gamma)``, unnormalised
discounted returns):

* ``solve_cmdp``: the occupancy-measure LP of a CMDP, the offline problem eq_2 without
  (or with) its proximity constraint::

      max_{mu >= 0}  <mu, f>
      s.t.  sum_a mu(s', a) - gamma sum_{s, a} P(s' | s, a) mu(s, a) = d0(s')   (flow)
            <mu, c_j> <= kappa_j                                               (costs)

  over the unnormalised occupancy ``mu = d / (1 - gamma)``, so that ``<mu, nu> = J_nu``.
  The solver sees ``x = S mu`` (the flow rows are rescaled so their right-hand side
  ``S d0`` is 1 for a uniform ``d0``: with the raw ``(1 - gamma) / S`` right-hand side an
  interior-point solver's absolute feasibility tolerance is ~1e-3 relative per row).
* ``solve_lexicographic``: Definition 3 (``definition_3``, LexiSafe-MC) literally, and
  Definition 1 (``definition_1``, LexiSafe-SC) as its case K = 1: stage ``j`` minimises
  ``J_c[order[j]]`` over the policies meeting every earlier stage's constraint
  ``J_c[order[i]] <= kappa[order[i]]``; the last stage maximises ``J_r``
  (:mod:`.lexicographic`).
* Restrictions to the behaviour policy (the "offline" part of eq_2):

  - ``Support(pi_b=... | mask=... | counts=...)``: occupancy zero on pairs the behaviour
    policy (or the dataset) never takes. Linear; the pairs are simply left out of the LP.
  - ``KLBall(pi_b, eps_kl)``: the occupancy-weighted KL constraint

        E_{s ~ d^pi}[KL(pi(.|s) || pi_b(.|s))] = sum_{s,a} d(s,a) log(d(s,a) / (d_s(s) pi_b(a|s)))
                                              <= eps_kl,

    jointly convex in ``d`` (a sum of relative entropies of ``d`` against the linear map
    ``d_s pi_b``). It implies ``Support(pi_b)``. By default it is solved through its
    Lagrangian dual (:mod:`.kl_dual`: Newton on the multipliers ``eta`` (KL) and ``lambda``
    (costs), each inner problem a KL-regularised MDP at temperature ``eta (1 - gamma)``
    solved exactly by soft policy iteration; duality gap within ``KL_DUAL_RTOL = 1e-9`` of
    the value scale), with the exponential-cone program (Clarabel, ``solver="CLARABEL"``)
    as its fallback.

**How KLBall differs from the paper.** definition_1 / definition_3 / eq_2 bound
``E_{s ~ D}[KL(pi(.|s) || pi_b(.|s))]``: the per-state KL is weighted by the *dataset's*
state distribution ``D`` (``d^{pi_b}`` in the limit of infinite data), which does not move
with ``pi``. Written in occupancy space that is ``sum_s D(s) KL(d(s,.)/d_s(s) || pi_b(.|s))``,
which is not convex in ``d`` (the weights ``D(s) / d_s(s)`` depend on the variable), while
in policy space the constraint is convex but ``J(pi)`` is not concave. ``KLBall`` weights
the same per-state KL by ``d^pi`` itself, the policy's own state occupancy, which keeps the
problem convex and exactly solvable. The two agree when ``pi = pi_b`` (both are 0) and
differ in general: a policy that moves its occupancy towards states where it departs
from ``pi_b`` pays more under ``KLBall`` than under the paper's weighting, and vice versa.
For small problems, :func:`solve_kl_dataset_weighted` solves the paper's version
**locally** (SLSQP over the policy simplex from several starts; a clearly labelled local
optimum, a lower bound on the true maximum, not a certificate).

**Backends.** ``backend="lp"`` (:mod:`.program`): LPs go to HiGHS directly
(``scipy.optimize.linprog``, interior point with crossover, presolve off), on sparse
matrices built once and vectorised; there is no cvxpy in that path. The fallback (and
``solver="CLARABEL"``) is Clarabel's own Python API on the same sparse matrices (CSC),
tolerances 1e-10. A ``KLBall`` goes to the KL dual (:mod:`.kl_dual`), for ``solve_cmdp``
and for every stage of ``solve_lexicographic``; with ``solver="CLARABEL"`` (or a prebuilt
``OccupancyProgram``) to the cone program, Clarabel's API directly (one exponential
cone per allowed pair), with Clarabel through cvxpy (``"CVXPY:CLARABEL"``) as its fallback;
``solver="SCS"`` (through cvxpy) misses 1e-6 at its defaults, so its answers carry an
"inaccurate" warning. ``backend="decomposition"`` (:mod:`.decomposition`): column
generation over deterministic policies, for large models with ``Support`` restrictions
(stabilised pricing, warm-started Krylov solves: :mod:`.decomposition`).
benchmarks/README.md has the measured speeds of each.

**Statuses** (:mod:`.statuses`, one table per solver): optimal -> a result; infeasible ->
``InfeasibleError`` naming the first constraint (in priority order) that cannot be met and
its least achievable value; anything else -> one fallback, then ``SolverError`` with the
statuses and the solvers tried; an inaccurate optimum warns (``SolverInaccurateWarning``).

**Verification.** Every answer is checked by exact policy evaluation (``evaluation.evaluate``)
of the recovered stationary policy; the ``Solution`` reports those exact values (the
program's own value is kept as ``objective``), and a disagreement above ``VERIFY_RTOL``
warns.

**Policy recovery and unvisited states.** ``pi(a|s) = d(s, a) / d_s(s)`` where
``d_s(s) > UNVISITED_RTOL * max d_s``. States below that (never visited by the optimal
occupancy, so their actions do not change any return) get the behaviour policy of the
restriction, restricted to its allowed actions and renormalised, or, without a behaviour
policy, the uniform policy over the allowed actions (over all actions if none is allowed).

**Layout.** Imports run one way: :mod:`.linear` (warm-started policy-evaluation solves)
and :mod:`.base` (restrictions, results, tolerances, shared checks) <- :mod:`.statuses` <-
:mod:`.program` and :mod:`.decomposition` (the two backends) <- :mod:`.kl_dual` (the KL
dual, which falls back to the program) <- :mod:`.lexicographic` (the one stage loop) <-
:mod:`.constrained` (``solve_cmdp``) <- :mod:`.kl_local`.
"""

from .base import (
    BACKENDS,
    HOLD_RTOL,
    KL_DUAL_RTOL,
    UNVISITED_RTOL,
    VERIFY_RTOL,
    Duals,
    KLBall,
    LexicographicResult,
    Restriction,
    Solution,
    SolverInaccurateWarning,
    StageResult,
    Support,
    occupancy_kl,
    policy_from_occupancy,
)
from .constrained import solve_cmdp
from .decomposition import ColumnPool
from .kl_dual import solve_kl_dual
from .kl_local import solve_kl_dataset_weighted
from .lexicographic import solve_lexicographic
from .program import OccupancyProgram

__all__ = [
    "Support",
    "KLBall",
    "Restriction",
    "Duals",
    "Solution",
    "StageResult",
    "LexicographicResult",
    "OccupancyProgram",
    "ColumnPool",
    "SolverInaccurateWarning",
    "solve_cmdp",
    "solve_lexicographic",
    "solve_kl_dataset_weighted",
    "solve_kl_dual",
    "occupancy_kl",
    "policy_from_occupancy",
    "BACKENDS",
    "VERIFY_RTOL",
    "UNVISITED_RTOL",
    "HOLD_RTOL",
    "KL_DUAL_RTOL",
]
