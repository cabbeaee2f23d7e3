"""A stopping rule for training: stop when the multipliers, the policy and the critic losses
have all stopped moving over a window of updates.

The rule is declared here, before any run uses it, and every run that uses it records
whether it met it (``TrainResult.converged``), the steps it used, and the final changes
(``TrainResult.changes``). A run that reaches its step budget without meeting the rule is
*not converged*: callers keep such runs out of verdicts and tables or label them.

The rule, checked every ``check_every`` updates once ``window`` updates have run (and not
before ``min_steps``), on every agent (all must pass):

1. **Multipliers.** For each ``lambda_j`` (trainers that have them), the largest distance
   between its value now and at any check in the last ``window`` updates is at most
   ``tol_lambda * max(1, |lambda_j|)``. An open-loop multiplier that drifts at a constant
   rate (the printed recipe, ``alg.lambda_update``) never passes: it has no fixed point.
2. **Policy.** The largest distance between the policy now and at any check in the window is
   at most ``tol_policy``, measured as

   - with a tabular model (``train(..., stop_cmdp=...)``): the exact returns ``J_r`` and
     every ``J_cj`` of the policy's table (``lexi_tabular.evaluate``), divided by the value
     scale ``max(r_max, c_max) / (1 - gamma)``;
   - otherwise: the action probabilities ``pi(a|s)`` on the dataset's distinct states
     (categorical policies), or the mean action over ``max_action`` (Gaussian ones), on at
     most ``MAX_PROBE_STATES`` of them, largest absolute change.
3. **Phases.** A trainer with a sequential phase schedule (LexiSafe's ``schedule =
   "sequential"``) is in its last (reward) phase at every check of the window: a phase that
   stands still before it hands over is not the run's end.
4. **Critic losses.** Every critic loss the trainer reports (``CRITIC_LOSSES``) has
   plateaued: the means of its logged values over the two halves of the window differ by
   at most ``tol_loss`` times the first half's mean, plus ``loss_atol``.

Minibatch training at a constant learning rate keeps moving by its sampling noise and may
never pass at a small tolerance; full-batch training on the compressed dataset
(``LexiSafeConfig.full_batch``) is deterministic and does.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

__all__ = ["StoppingRule", "ConvergenceMonitor", "CRITIC_LOSSES", "MAX_PROBE_STATES"]

#: The loss names (keys of ``trainer.update``'s dict) that the plateau test reads.
CRITIC_LOSSES = (
    "q_loss",
    "v_loss",
    "fqe_loss",
    "nu_loss",
    "q_loss_reward",
    "q_loss_cost",
    "behaviour_loss",
)

#: The policy is probed on at most this many distinct dataset states.
MAX_PROBE_STATES = 1024


@dataclass(frozen=True)
class StoppingRule:
    """The convergence criterion of ``lexi_deep.train`` (module doc: the three tests)."""

    window: int = 1000
    """Updates over which every change is measured."""
    check_every: int = 100
    """Updates between two checks (a divisor of ``window``)."""
    tol_policy: float = 1e-3
    """Largest change of the policy over the window (probabilities, or J / value scale)."""
    tol_lambda: float = 1e-3
    """Largest change of each multiplier over the window, relative to ``max(1, |lambda|)``."""
    tol_loss: float = 1e-2
    """Largest relative change of each critic loss's half-window mean."""
    loss_atol: float = 1e-6
    """Absolute slack of the loss plateau test (losses that reach 0 plateau)."""
    min_steps: int = 0
    """No run stops before this many updates."""

    def __post_init__(self) -> None:
        for name in ("window", "check_every"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name} = {v!r}: must be an integer >= 1")
        if self.window % self.check_every:
            raise ValueError(
                f"window = {self.window}: must be a multiple of check_every = {self.check_every}"
            )
        for name in ("tol_policy", "tol_lambda", "tol_loss", "loss_atol"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} = {v!r}: must be a finite number >= 0")
        if not isinstance(self.min_steps, int) or self.min_steps < 0:
            raise ValueError(f"min_steps = {self.min_steps!r}: must be an integer >= 0")


class ConvergenceMonitor:
    """Applies a ``StoppingRule`` to one run: ``record(step, info)`` after every update,
    ``check(step)`` at the checks; ``changes`` holds the last measured changes.

    Args:
        rule: the criterion.
        trainer: the trainer (its ``policy``, and ``lam`` where it has multipliers).
        buffer: the run's ``ReplayBuffer`` (its distinct states are the probe states).
        cmdp: a ``lexi_tabular.TabularCMDP`` whose states the buffer's one-hot or
            ``features`` rows index: the policy is then compared by its exact returns.
        features: the ``(S, d)`` feature table of ``cmdp``'s states (default one-hot).
        max_action: the Gaussian policy's action bound (continuous actions).
    """

    def __init__(
        self,
        rule: StoppingRule,
        trainer: Any,
        buffer: Any,
        *,
        cmdp: Any = None,
        features: Any = None,
        max_action: float = 1.0,
    ):
        self.rule, self.trainer, self.cmdp = rule, trainer, cmdp
        self.features, self.max_action = features, float(max_action)
        n = rule.window // rule.check_every + 1
        self.snapshots: deque[tuple[int, dict[str, np.ndarray]]] = deque(maxlen=n)
        self.losses: dict[str, deque[tuple[int, float]]] = {}
        self.changes: dict[str, float] = {}
        self.met = False
        self.agent_converged = np.zeros(trainer.config.n_agents, bool)
        """Per agent, whether its policy and multipliers met the rule at the last check (the
        critic losses, logged as means over the agents, are tested for all at once)."""
        policy = trainer.policy
        self.discrete = bool(getattr(policy, "discrete", False))
        if cmdp is None:
            obs = torch.unique(buffer.obs, dim=0)[:MAX_PROBE_STATES]
            G = trainer.config.n_agents
            self.probe = obs.expand(G, *obs.shape).contiguous()
        else:
            r_max = float(np.max(cmdp.r)) if cmdp.r.size else 0.0
            c_max = float(np.max(cmdp.c)) if np.size(cmdp.c) else 0.0
            self.scale = max(r_max, c_max, 1e-12) / (1.0 - cmdp.gamma)

    # -- what is measured ---------------------------------------------------------------
    @torch.no_grad()
    def _policy_snapshot(self) -> np.ndarray:
        policy = self.trainer.policy
        if self.cmdp is not None:
            from lexi_tabular.evaluation import evaluate

            from .evaluation import policy_table

            G = self.trainer.config.n_agents
            out = []
            for g in range(G):
                pv = evaluate(
                    self.cmdp, policy_table(policy, self.cmdp.S, features=self.features, agent=g)
                )
                out.append(np.concatenate([[pv.J_r], np.asarray(pv.J_c)]) / self.scale)
            return np.asarray(out)
        if self.discrete:
            return policy.probs(self.probe).double().cpu().numpy()
        a = policy.act(self.probe, deterministic=True)
        return (a / self.max_action).double().cpu().numpy()

    def _final_phase(self) -> bool:
        t = self.trainer
        if getattr(t.config, "schedule", "interleaved") != "sequential" or not hasattr(t, "K"):
            return True
        return int(t.phase) >= int(t.K)

    def _snapshot(self) -> dict[str, np.ndarray]:
        snap = {"policy": self._policy_snapshot(), "final_phase": np.array(self._final_phase())}
        lam = getattr(self.trainer, "lam", None)
        if isinstance(lam, torch.Tensor):
            snap["lambda"] = lam.detach().double().cpu().numpy()
        return snap

    # -- the rule -----------------------------------------------------------------------
    def record(self, step: int, info: dict[str, float]) -> None:
        """Log the critic losses of update ``step`` (1-based count of updates done)."""
        keep = self.rule.window
        for k in CRITIC_LOSSES:
            if k in info:
                d = self.losses.setdefault(k, deque())
                d.append((step, float(info[k])))
                while d and d[0][0] <= step - keep:
                    d.popleft()

    def due(self, step: int) -> bool:
        """Whether ``step`` is a check point of the rule."""
        return step % self.rule.check_every == 0

    def check(self, step: int) -> bool:
        """Take a snapshot at ``step`` and return whether the rule is met there."""
        rule = self.rule
        now = self._snapshot()
        self.snapshots.append((step, now))
        full = step - self.snapshots[0][0] >= rule.window
        final = all(bool(old["final_phase"]) for _, old in self.snapshots)
        ch: dict[str, float] = {"final_phase": float(final)}
        # per agent; the run meets the rule when every agent does
        agent_ok = np.full(self.trainer.config.n_agents, full and step >= rule.min_steps and final)
        for key, value in now.items():
            if key == "final_phase":
                continue
            # each agent's largest change over the window (agents lead every snapshot array)
            diffs = [np.abs(value - old[key]) for _, old in self.snapshots]
            if key == "lambda":
                diffs = [d / np.maximum(1.0, np.abs(value)) for d in diffs]
            per_agent = np.max([d.reshape(len(d), -1).max(axis=1, initial=0.0) for d in diffs], 0)
            tol = rule.tol_lambda if key == "lambda" else rule.tol_policy
            ch[f"{key}_change"] = float(per_agent.max())
            agent_ok &= per_agent <= tol
        half = step - rule.window / 2
        for k, d in self.losses.items():
            first = [v for s, v in d if s <= half]
            second = [v for s, v in d if s > half]
            if not first or not second:
                agent_ok[:] = False
                continue
            m1, m2 = float(np.mean(first)), float(np.mean(second))
            rel = abs(m2 - m1) / (abs(m1) + rule.loss_atol)
            ch[f"{k}_change"] = rel
            agent_ok &= abs(m2 - m1) <= rule.tol_loss * abs(m1) + rule.loss_atol
        self.changes, self.met = ch, bool(agent_ok.all())
        self.agent_converged = agent_ok
        return self.met

    # -- resume -------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """The window's snapshots and losses (plain values and tensors), for checkpoints."""
        return {
            "snapshots": [
                (s, {k: torch.as_tensor(v) for k, v in snap.items()}) for s, snap in self.snapshots
            ],
            "losses": {k: list(d) for k, d in self.losses.items()},
            "changes": dict(self.changes),
            "met": self.met,
            "agent_converged": torch.as_tensor(self.agent_converged),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what ``state_dict`` returned."""
        self.snapshots.clear()
        for s, snap in state["snapshots"]:
            self.snapshots.append((int(s), {k: v.numpy() for k, v in snap.items()}))
        self.changes, self.met = dict(state["changes"]), bool(state["met"])
        self.agent_converged = state["agent_converged"].numpy().astype(bool)
        self.losses = {
            k: deque((int(s), float(v)) for s, v in d) for k, d in state["losses"].items()
        }
