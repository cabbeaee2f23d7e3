"""Families of CMDPs. Each takes an ``rng`` (a ``numpy.random.Generator`` or a seed,
``lexi_tabular.rng``) and records its parameters in ``cmdp.info`` (``generator``,
``params``, ``seed`` when an integer seed was given) so datasets and reports can say where
they came from.

Families, one module each:

- ``garnet``: random sparse CMDPs, the standard offline-RL testbed.
- ``gridworld``: ``hazard_gridworld`` (+ ``render_gridworld``): walls, a terminal goal,
  hazard cells (cost 0) and a proximity-to-hazard cost (cost 1), with slip.
- ``driving``: ``driving_cmdp``, a small driving CMDP with ordered costs crash (cost 0) and
  speed violation (cost 1) and a progress reward: the tabular counterpart of the paper's
  MetaDrive ablation (``fig:lexi_multi_cost``, orders Crash -> Speed -> Reward and
  Speed -> Crash -> Reward).
- ``families``: the one-knob families ``horizon_family`` (gamma), ``cost_count_family`` (K),
  ``state_count_family`` (S).
- ``hard``: hard instances of offline-RL lower bounds, ``hard_two_arm`` and ``hard_chain``.
- ``gym_import``: ``from_gymnasium``, a gymnasium toy-text environment (FrozenLake,
  CliffWalking, Taxi) as a ``TabularCMDP``; ``gym_return`` maps an exact return back to the
  environment's reward units.

Signals are expected per-pair values: a reward or cost paid on a transition
``(s, a, s2)`` enters the model as ``r(s, a) = sum_s2 P(s2|s,a) R(s, a, s2)``; this leaves
every ``J`` unchanged. Episodes that end go to an absorbing state with zero reward and zero
cost, marked in ``cmdp.terminal``, so every model is infinite-horizon discounted. (Zero in
the source's units: ``from_gymnasium`` maps negative rewards by a positive affine map applied
to every step, so its absorbing state pays the image of 0, which keeps every policy's rank;
``gym_import``'s docstring proves it.)
"""

from ..cmdp import SPARSE_ABOVE as SPARSE_ABOVE  # the sparse-by-default size, re-exported
from ..rng import as_rng
from .driving import DRIVING_ACTIONS, driving_cmdp
from .families import cost_count_family, horizon_family, state_count_family
from .garnet import garnet
from .gridworld import DEFAULT_GRID, hazard_gridworld, render_gridworld
from .gym_import import from_gymnasium, gym_return
from .hard import hard_chain, hard_two_arm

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
