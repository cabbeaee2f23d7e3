"""A ``TabularCMDP`` as a ``gymnasium.Env``.

``step`` follows the safety-gymnasium / DSRL convention: the reward is the model's
``r(s, a)`` and ``info["cost"]`` is one scalar cost, here cost 0, the most important one
(costs are indexed by priority), or ``0.0`` when ``K = 0``; ``info["costs"]``
holds all ``K`` costs ``c[:, s, a]``. Signals are the model's expected per-pair values, so
discounted Monte Carlo returns estimate ``evaluate(cmdp, pi).J_r`` and ``J_c`` without bias.

Registered ids (``register_envs()``, called on import and idempotent):
``lexisafe/Garnet-v0``, ``lexisafe/HazardGrid-v0``, ``lexisafe/Driving-v0``; each builds its
model from the ``gymnasium.make`` keyword arguments through ``make_env``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import scipy.sparse as sp
from gymnasium import spaces

from .cmdp import TabularCMDP
from .generators import driving_cmdp, garnet, hazard_gridworld, render_gridworld

__all__ = ["TabularCMDPEnv", "make_env", "register_envs", "ENV_IDS"]


class TabularCMDPEnv(gym.Env):
    """A finite CMDP as a gymnasium environment with ``Discrete`` spaces.

    Args:
        cmdp: the model; dense or sparse ``P`` (a dense one is converted to CSR rows once).
        max_episode_steps: if given, ``truncated`` becomes true after this many steps.
        render_mode: ``None`` or ``"ansi"`` (a text frame: the grid for a
            ``hazard_gridworld`` model, else the step and the state's name).

    ``reset(seed=...)`` draws ``s0 ~ d0`` with ``self.np_random``; ``step(a)`` draws
    ``s2 ~ P(. | s, a)`` and returns ``(s2, r(s, a), terminated, truncated, info)``, with
    ``terminated`` true when ``s2`` is a terminal state (``cmdp.terminal``; never, if the
    model has no mask) and ``info = {"cost": c[0, s, a], "costs": c[:, s, a]}``.
    """

    metadata = {"render_modes": ["ansi"], "render_fps": 4}

    def __init__(
        self,
        cmdp: TabularCMDP,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
    ) -> None:
        if not isinstance(cmdp, TabularCMDP):
            raise TypeError(f"cmdp: expected a TabularCMDP, got {type(cmdp).__name__}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode = {render_mode!r}: expected None or 'ansi'")
        if max_episode_steps is not None and int(max_episode_steps) < 1:
            raise ValueError(f"max_episode_steps = {max_episode_steps}: must be >= 1")
        self.cmdp = cmdp
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        self.render_mode = render_mode
        self.observation_space = spaces.Discrete(cmdp.S)
        self.action_space = spaces.Discrete(cmdp.A)
        P = cmdp.P if cmdp.is_sparse else sp.csr_matrix(cmdp.P_flat)
        self._indptr = P.indptr
        self._indices = P.indices
        self._data = P.data
        self._terminal = (
            np.zeros(cmdp.S, dtype=bool) if cmdp.terminal is None else np.asarray(cmdp.terminal)
        )
        self._d0_cdf = np.cumsum(cmdp.d0)
        self._state: int | None = None
        self._t = 0

    def _draw(self, cdf: np.ndarray) -> int:
        u = self.np_random.random() * cdf[-1]
        return min(int(np.searchsorted(cdf, u, side="right")), cdf.shape[0] - 1)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[int, dict[str, Any]]:
        """Start an episode: ``s0 ~ d0`` (``options={"state": s}`` starts from ``s``)."""
        super().reset(seed=seed)
        if options is not None and "state" in options:
            s = int(options["state"])
            if not 0 <= s < self.cmdp.S:
                raise ValueError(f"options['state'] = {s}: out of range for S = {self.cmdp.S}")
            self._state = s
        else:
            self._state = self._draw(self._d0_cdf)
        self._t = 0
        return self._state, {}

    def step(self, action: Any) -> tuple[int, float, bool, bool, dict[str, Any]]:
        """One transition; see the class docstring for what is returned."""
        if self._state is None:
            raise RuntimeError("step() called before reset()")
        if not self.action_space.contains(action):
            raise ValueError(f"action = {action!r}: not in {self.action_space}")
        s, a = self._state, int(action)
        row = s * self.cmdp.A + a
        lo, hi = self._indptr[row], self._indptr[row + 1]
        s2 = int(self._indices[lo + self._draw(np.cumsum(self._data[lo:hi]))])
        reward = float(self.cmdp.r[s, a])
        costs = np.array(self.cmdp.c[:, s, a], dtype=np.float64)
        self._state = s2
        self._t += 1
        terminated = bool(self._terminal[s2])
        truncated = (
            not terminated
            and self.max_episode_steps is not None
            and self._t >= self.max_episode_steps
        )
        info = {"cost": float(costs[0]) if costs.size else 0.0, "costs": costs}
        return s2, reward, terminated, bool(truncated), info

    def render(self) -> str | None:
        """The ``"ansi"`` frame (a string), or ``None`` without a render mode."""
        if self.render_mode != "ansi":
            return None
        if self.cmdp.info.get("generator") == "hazard_gridworld":
            return render_gridworld(self.cmdp, state=self._state) + "\n"
        if self._state is None:
            return "(not reset)\n"
        names = self.cmdp.state_names
        name = names[self._state] if names is not None else str(self._state)
        return f"t={self._t} state={name}\n"


#: The registered ids and the generator each builds with.
ENV_IDS = {
    "lexisafe/Garnet-v0": "garnet",
    "lexisafe/HazardGrid-v0": "hazard_gridworld",
    "lexisafe/Driving-v0": "driving_cmdp",
}

_GENERATORS = {"garnet": garnet, "hazard_gridworld": hazard_gridworld, "driving_cmdp": driving_cmdp}
_DEFAULTS: dict[str, dict[str, Any]] = {
    "garnet": {"S": 20, "A": 4, "branching": 3, "K": 2, "gamma": 0.95, "rng": 0},
    "hazard_gridworld": {},
    "driving_cmdp": {},
}


def make_env(
    generator: str,
    *,
    max_episode_steps: int | None = None,
    render_mode: str | None = None,
    **kwargs: Any,
) -> TabularCMDPEnv:
    """The entry point of the registered ids: ``generator(**kwargs)`` as a ``TabularCMDPEnv``.

    ``generator`` is ``"garnet"`` (defaults ``S=20, A=4, branching=3, K=2, gamma=0.95,
    rng=0``: a registered Garnet is a fixed model unless ``rng`` is passed),
    ``"hazard_gridworld"`` or ``"driving_cmdp"``; ``kwargs`` go to the generator.
    """
    if generator not in _GENERATORS:
        raise ValueError(f"generator = {generator!r}: expected one of {sorted(_GENERATORS)}")
    cmdp = _GENERATORS[generator](**{**_DEFAULTS[generator], **kwargs})
    return TabularCMDPEnv(cmdp, max_episode_steps=max_episode_steps, render_mode=render_mode)


def register_envs() -> list[str]:
    """Register ``ENV_IDS`` with gymnasium (idempotent: an id already there is left alone).

    Each gets ``max_episode_steps=200`` from gymnasium's ``TimeLimit`` (override it in
    ``gymnasium.make``). Returns the ids.
    """
    for env_id, generator in ENV_IDS.items():
        if env_id not in gym.envs.registry:
            gym.register(
                id=env_id,
                entry_point="lexi_tabular.envs:make_env",
                kwargs={"generator": generator},
                max_episode_steps=200,
            )
    return list(ENV_IDS)


register_envs()
