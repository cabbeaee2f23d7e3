"""Exceptions of lexisafe-check.

Each subclasses the closest builtin, so ``except ValueError`` still catches bad input.
No ``assert`` guards user input anywhere in the project.
"""

from __future__ import annotations

__all__ = [
    "InvalidCMDPError",
    "InvalidPolicyError",
    "InvalidDatasetError",
    "InfeasibleError",
    "SolverError",
]


class InvalidCMDPError(ValueError):
    """A CMDP array breaks a rule; the message names the array, the index and the rule."""


class InvalidPolicyError(ValueError):
    """A policy table is not a valid (S, A) stochastic matrix for the model it is used with."""


class InvalidDatasetError(ValueError):
    """An offline dataset is malformed; the message names the key and the problem."""


class InfeasibleError(ValueError):
    """A constraint or lexicographic stage cannot be met.

    Attributes:
        constraint: which constraint or stage (e.g. ``"stage 1 (cost 0)"``).
        least_value: the least value achievable for that constraint, in the units of J.
    """

    def __init__(self, message: str, *, constraint: str | None = None, least_value=None):
        super().__init__(message)
        self.constraint = constraint
        self.least_value = least_value


class SolverError(RuntimeError):
    """A numerical solver broke down; says the solver, its status and what was tried."""

    def __init__(
        self,
        message: str,
        *,
        solver: str | None = None,
        status: str | None = None,
        tried: tuple[str, ...] = (),
    ):
        super().__init__(message)
        self.solver = solver
        self.status = status
        self.tried = tuple(tried)
