"""``LexiSafeConfig``: every hyperparameter of LexiSafe and its baselines in one frozen dataclass.

Defaults are the paper's hyperparameter table (``table:hyper_params``) where it gives one;
the rest (thresholds, smoothing, schedule, clip, network depth) are this implementation's
choices and say so in their docstrings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from .device import parse_device

__all__ = ["LexiSafeConfig", "LOSS_VARIANTS", "SCHEDULES", "episodic_to_value_threshold"]

#: Loss variants, mirroring ``lexi_tabular.algorithms``: ``"printed"`` is eq_8..eq_18 exactly
#: as printed; ``"intended"`` flips the sign of the reward-phase loss (see ``losses``).
LOSS_VARIANTS = ("printed", "intended")
#: Phase schedules: every step runs all phases (Algorithms 1 and 2 as printed), or one phase
#: at a time (the behaviour of Figure ``fig:lexi_multi_cost``).
SCHEDULES = ("interleaved", "sequential")


def episodic_to_value_threshold(kappa_episode: float, horizon: int, gamma: float) -> float:
    """Convert an undiscounted per-episode cost budget (DSRL's ``kappa``) to a threshold on
    the discounted cost value ``V^c(s)`` used by Algorithms 1 and 2.

    Rule: the budget is spread evenly over the episode, ``kappa_episode / horizon`` per step,
    and discounted over the same horizon::

        kappa_value = (kappa_episode / horizon) * (1 - gamma**horizon) / (1 - gamma)

    so a policy paying exactly the average allowed cost every step sits on the threshold.
    """
    if horizon < 1:
        raise ValueError(f"horizon = {horizon}: must be >= 1")
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma = {gamma}: must lie in [0, 1)")
    if not (math.isfinite(kappa_episode) and kappa_episode >= 0):
        raise ValueError(f"kappa_episode = {kappa_episode}: must be finite and >= 0")
    return float(kappa_episode / horizon * (1.0 - gamma**horizon) / (1.0 - gamma))


@dataclass(frozen=True)
class LexiSafeConfig:
    """Hyperparameters of LexiSafe-SC/-MC (Algorithms 1 and 2) and of the baselines."""

    batch_size: int = 2048
    """Minibatch size |B| (paper: 2048)."""
    gamma: float = 0.995
    """Discount factor (paper: 0.995)."""
    beta_c: float = 1.0
    """Inverse temperature of the cost-phase AWR weight (paper: 1)."""
    beta_r: float = 1.0
    """Inverse temperature of the reward-phase AWR weight (paper: 1)."""
    xi_reward: float = 0.7
    """Expectile of the reward value loss eq_4 (paper: 0.7)."""
    xi_cost: float = 0.7
    """Expectile of the cost value loss eq_6 (paper: 0.7)."""
    actor_lr: float = 3e-4
    """Adam learning rate of the policy in every phase, nu_c and nu_r for theta (paper: 3e-4)."""
    critic_lr: float = 3e-5
    """Adam learning rate of all Q and V networks (paper: 3e-5)."""
    lambda_lr: float = 1e-4
    """Step size nu_lambda of the projected Lagrange-multiplier update (paper: 1e-4)."""
    hidden: int = 128
    """Width of every hidden layer of every MLP (paper: 128)."""
    n_layers: int = 2
    """Number of hidden layers of every MLP (not in the paper's table; CORL's IQL uses 2)."""
    tau: float = 0.005
    """Soft (Polyak) update rate of the target Q networks (paper: 0.005)."""
    kappa: tuple[float, ...] = (1.0,)
    """Thresholds kappa_j on the discounted cost value, one per dataset cost column (length K);
    see ``episodic_to_value_threshold`` for DSRL's per-episode budgets."""
    cost_order: tuple[int, ...] | None = None
    """Lexicographic priority: dataset cost columns, most important first; None = 0, 1, ..."""
    alpha: float = 0.1
    """Exponential smoothing alpha of the cost estimate (``alg:lexisafe_multi_single_theta_clean
    L10``); 1 = no smoothing, i.e. ``alg:algorithm``'s raw batch estimate. Not in the paper's
    table."""
    lambda_init: float = 0.0
    """Initial value of every Lagrange multiplier lambda_j (>= 0)."""
    schedule: str = "interleaved"
    """Phase schedule: 'interleaved' (all phases every step) or 'sequential'."""
    phase_steps: int = 10_000
    """Sequential schedule: most steps a cost phase runs before the next phase starts."""
    phase_min_steps: int = 0
    """Sequential schedule: fewest steps a cost phase runs before its threshold test counts."""
    exp_clip: float = 100.0
    """Upper clip of every exponential AWR weight (CORL's EXP_ADV_MAX)."""
    twin_critics: bool = True
    """Two Q networks per objective; min over them for the reward, max for costs."""
    variant: str = "intended"
    """Policy-loss variant: 'printed' (eq_8..eq_18 as printed) or 'intended'."""
    cost_phase_lagrange: bool = False
    """Cost phase j also penalises higher-priority costs i<j by lambda_i A^c_i (Pi_{j-1} of
    Definition 3); off = the loss of eq_15 as printed."""
    log_std_min: float = -20.0
    """Lower clamp of the Gaussian policy's log standard deviation (continuous actions)."""
    log_std_max: float = 2.0
    """Upper clamp of the Gaussian policy's log standard deviation (continuous actions)."""
    n_agents: int = 1
    """Independent agents trained as one batched computation (stacked ensembles)."""
    seed: int = 0
    """Seed of parameter initialisation and minibatch sampling."""
    device: str = "cpu"
    """Where the run's tensors live: 'cpu', 'cuda', 'cuda:1', 'mps' (``lexi_deep.device``:
    initialisation and minibatch indices are drawn on the CPU and moved, so a seed gives the
    same networks and batches everywhere; a missing device is a ``DeviceUnavailableError``
    when the trainer is built)."""

    def __post_init__(self) -> None:
        def need(ok: bool, name: str, rule: str) -> None:
            if not ok:
                raise ValueError(f"{name} = {getattr(self, name)!r}: {rule}")

        for name in ("batch_size", "hidden", "n_layers", "phase_steps", "n_agents"):
            need(
                isinstance(getattr(self, name), int) and getattr(self, name) >= 1,
                name,
                "must be an integer >= 1",
            )
        need(
            isinstance(self.phase_min_steps, int) and self.phase_min_steps >= 0,
            "phase_min_steps",
            "must be an integer >= 0",
        )
        need(0.0 <= self.gamma < 1.0, "gamma", "must lie in [0, 1)")
        for name in ("beta_c", "beta_r"):
            need(
                math.isfinite(getattr(self, name)) and getattr(self, name) >= 0,
                name,
                "must be finite and >= 0",
            )
        for name in ("xi_reward", "xi_cost"):
            need(0.0 < getattr(self, name) < 1.0, name, "must lie in (0, 1)")
        for name in ("actor_lr", "critic_lr"):
            need(
                math.isfinite(getattr(self, name)) and getattr(self, name) > 0,
                name,
                "must be finite and > 0",
            )
        need(
            math.isfinite(self.lambda_lr) and self.lambda_lr >= 0,
            "lambda_lr",
            "must be finite and >= 0",
        )
        need(0.0 < self.tau <= 1.0, "tau", "must lie in (0, 1]")
        object.__setattr__(self, "kappa", tuple(float(k) for k in self.kappa))
        need(all(not math.isnan(k) for k in self.kappa), "kappa", "must not contain NaN")
        if self.cost_order is not None:
            object.__setattr__(self, "cost_order", tuple(int(i) for i in self.cost_order))
            need(
                sorted(self.cost_order) == list(range(len(self.kappa))),
                "cost_order",
                f"must be a permutation of 0..{len(self.kappa) - 1} (one entry per kappa)",
            )
        need(0.0 < self.alpha <= 1.0, "alpha", "must lie in (0, 1]")
        need(
            math.isfinite(self.lambda_init) and self.lambda_init >= 0,
            "lambda_init",
            "must be finite and >= 0",
        )
        need(self.schedule in SCHEDULES, "schedule", f"must be one of {SCHEDULES}")
        need(self.variant in LOSS_VARIANTS, "variant", f"must be one of {LOSS_VARIANTS}")
        need(self.exp_clip > 0, "exp_clip", "must be > 0 (use inf for no clip)")
        need(
            self.log_std_min < self.log_std_max,
            "log_std_min",
            f"must be below log_std_max = {self.log_std_max}",
        )
        need(isinstance(self.seed, int) and self.seed >= 0, "seed", "must be an integer >= 0")
        need(isinstance(self.device, str), "device", "must be a device name such as 'cuda:0'")
        parse_device(self.device)

    @property
    def n_costs(self) -> int:
        """K, the number of cost columns (``len(kappa)``)."""
        return len(self.kappa)

    @property
    def order(self) -> tuple[int, ...]:
        """The priority order of the costs, resolved (``cost_order`` or ``0..K-1``)."""
        return self.cost_order if self.cost_order is not None else tuple(range(self.n_costs))

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """Names of all fields (for the test that each reaches what it configures)."""
        return tuple(f.name for f in fields(cls))
