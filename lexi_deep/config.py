"""``LexiSafeConfig``: every hyperparameter of LexiSafe and its baselines in one frozen dataclass.

Defaults are the paper's hyperparameter table (``table:hyper_params``) where it gives one;
the rest (thresholds, smoothing, schedule, clip, network depth) are this implementation's
choices and say so in their docstrings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from .device import parse_device

__all__ = [
    "LexiSafeConfig",
    "LOSS_VARIANTS",
    "SCHEDULES",
    "COST_ESTIMATES",
    "ADVANTAGE_SOURCES",
    "BETA_SCHEDULES",
    "LAMBDA_UNITS",
    "episodic_to_value_threshold",
]

#: Loss variants, mirroring ``lexi_tabular.algorithms``: ``"printed"`` is eq_8..eq_18 exactly
#: as printed; ``"intended"`` flips the sign of the reward-phase loss (see ``losses``).
LOSS_VARIANTS = ("printed", "intended")
#: Phase schedules: every step runs all phases (Algorithms 1 and 2 as printed), or one phase
#: at a time (the behaviour of Figure ``fig:lexi_multi_cost``).
SCHEDULES = ("interleaved", "sequential")
#: Where the multiplier's cost estimate comes from: the paper's batch mean of the IQL cost
#: value (open loop), or the closed-loop ``J_cj(pi_theta)`` of a fitted-Q evaluation critic.
COST_ESTIMATES = ("dataset_value", "policy")
#: Which critics give the policy steps' advantages: the IQL (behaviour, in-sample) critics,
#: or fitted-Q evaluation critics of the current policy (soft policy iteration).
ADVANTAGE_SOURCES = ("behaviour", "policy")
#: Temperature schedules: beta fixed, or geometric from beta_c / beta_r to beta_max.
BETA_SCHEDULES = ("constant", "geometric")
#: Units of lambda: the paper's (exponent ``beta A^r - lam A^c``) or reward per cost
#: (exponent ``beta (A^r - lam A^c)``, so lambda keeps its meaning while beta anneals).
LAMBDA_UNITS = ("paper", "reward")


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
    full_batch: bool = False
    """Every update on the whole dataset, compressed to its distinct rows weighted by their
    counts (``ReplayBuffer.compressed``): the exact empirical loss, deterministic;
    ``batch_size`` is then unused. Off: minibatches of ``batch_size`` drawn uniformly."""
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
    agent_gamma: tuple[float, ...] | None = None
    """One discount factor per agent (length ``n_agents``) in place of ``gamma``: agents at
    several horizons as one batched run (critic-based trainers: LexiSafe, IQL). None = ``gamma``
    for every agent."""
    agent_kappa: tuple[float, ...] | None = None
    """Per-agent thresholds in place of ``kappa``, agent-major: agent g's kappa_j at ``g * K +
    j`` (length ``n_agents * K``, K = ``len(kappa)``; LexiSafe only). None = ``kappa`` for every
    agent. Agents stay independent except in the sequential schedule's phase test, which ends
    a cost phase early only when every agent meets its own threshold."""
    seed: int = 0
    """Seed of parameter initialisation and minibatch sampling."""
    device: str = "cpu"
    """Where the run's tensors live: 'cpu', 'cuda', 'cuda:1', 'mps' (``lexi_deep.device``:
    initialisation and minibatch indices are drawn on the CPU and moved, so a seed gives the
    same networks and batches everywhere; a missing device is a ``DeviceUnavailableError``
    when the trainer is built)."""

    cost_estimate: str = "dataset_value"
    """The multiplier's cost estimate C_hat_j: 'dataset_value' (the paper's E_batch[V^c_IQL(s)],
    open loop) or 'policy' (closed loop: J_hat_cj = sum_n w_n sum_a pi(a|s0_n) Q^pi_cj(s0_n, a)
    of a fitted-Q evaluation critic of pi_theta over the trainer's initial states)."""
    advantages: str = "behaviour"
    """Advantages of the policy steps: 'behaviour' (the IQL critics, as printed) or 'policy'
    (fitted-Q evaluation critics of the current pi_theta for the reward and every cost)."""
    beta_schedule: str = "constant"
    """Temperature: 'constant' (beta_c, beta_r) or 'geometric' (beta_0 (beta_max/beta_0)^(t/T)
    with beta_0 = beta_c or beta_r, T = beta_anneal_steps, t the phase's step in the
    sequential schedule and the update count in the interleaved one; held at beta_max)."""
    beta_max: float = 1.0
    """Final temperature of the geometric schedule (unused when 'constant')."""
    beta_anneal_steps: int = 1
    """Steps T over which the geometric schedule reaches beta_max."""
    lambda_units: str = "paper"
    """'paper' (exponent beta_r A^r - sum lam_j A^c_j, as printed) or 'reward' (exponent
    beta (A^r - sum lam_j A^c_j): lam in reward per cost, lam_paper = beta lam)."""
    hold_slack: float | None = None
    """None: every lam_j ascends on C_tilde_j - kappa_j from step 0 (as printed). A number s:
    Definition 3's held stages -- lam_j stays at lambda_init until cost phase j ends, which
    fixes b_j = max(kappa_j, C_tilde_j + s); then lam_j ascends on C_tilde_j - b_j. Meant for
    schedule='sequential' (with 'interleaved' no phase ends, so every lam_j stays put)."""
    awr_normalize: bool = False
    """Subtract each agent's batch maximum from the AWR exponent before exp (weights in (0, 1],
    the same per-state fixed point; lets a large beta through the clip)."""

    @classmethod
    def corrected(cls, **overrides) -> LexiSafeConfig:
        """The corrected recipe (docs/paper_notes.md, ``lexi_tabular.lexisafe_corrected_tabular``):
        intended signs, closed-loop cost estimate and advantages of the current policy
        (fitted-Q evaluation), sequential Definition 3 stages (each cost phase runs its
        ``phase_steps``, Pi_{j-1} by Lagrange penalties, relaxed stages held at least value +
        slack), beta annealed geometrically to beta_max, lambda in reward units with
        ``lagrange_update`` on the closed-loop estimate, no smoothing. ``overrides`` replace
        any field (e.g. kappa, gamma, the step counts)."""
        base = dict(
            variant="intended",
            cost_estimate="policy",
            advantages="policy",
            schedule="sequential",
            cost_phase_lagrange=True,
            phase_steps=1000,
            phase_min_steps=1000,
            beta_schedule="geometric",
            beta_c=1.0,
            beta_r=1.0,
            beta_max=100.0,
            beta_anneal_steps=1000,
            lambda_units="reward",
            lambda_lr=1e-2,
            hold_slack=1e-3,
            awr_normalize=True,
            exp_clip=math.inf,
            alpha=1.0,
        )
        base.update(overrides)
        if "phase_steps" in overrides and "phase_min_steps" not in overrides:
            base["phase_min_steps"] = base["phase_steps"]
        return cls(**base)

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
        if self.agent_gamma is not None:
            object.__setattr__(self, "agent_gamma", tuple(float(g) for g in self.agent_gamma))
            need(
                len(self.agent_gamma) == self.n_agents
                and all(0.0 <= g < 1.0 for g in self.agent_gamma),
                "agent_gamma",
                f"must be {self.n_agents} discount factors (one per agent), each in [0, 1)",
            )
        if self.agent_kappa is not None:
            object.__setattr__(self, "agent_kappa", tuple(float(k) for k in self.agent_kappa))
            need(
                len(self.agent_kappa) == self.n_agents * len(self.kappa)
                and all(not math.isnan(k) for k in self.agent_kappa),
                "agent_kappa",
                f"must be n_agents * K = {self.n_agents} * {len(self.kappa)} thresholds "
                "(agent-major), none NaN",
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
        need(
            self.cost_estimate in COST_ESTIMATES,
            "cost_estimate",
            f"must be one of {COST_ESTIMATES}",
        )
        need(
            self.advantages in ADVANTAGE_SOURCES,
            "advantages",
            f"must be one of {ADVANTAGE_SOURCES}",
        )
        need(
            self.beta_schedule in BETA_SCHEDULES,
            "beta_schedule",
            f"must be one of {BETA_SCHEDULES}",
        )
        need(
            math.isfinite(self.beta_max) and self.beta_max > 0,
            "beta_max",
            "must be finite and > 0",
        )
        need(
            isinstance(self.beta_anneal_steps, int) and self.beta_anneal_steps >= 1,
            "beta_anneal_steps",
            "must be an integer >= 1",
        )
        if self.beta_schedule == "geometric":
            need(self.beta_c > 0 and self.beta_r > 0, "beta_c", "geometric schedule: beta_c, "
                 "beta_r must be > 0")  # fmt: skip
        need(self.lambda_units in LAMBDA_UNITS, "lambda_units", f"must be one of {LAMBDA_UNITS}")
        if self.hold_slack is not None:
            need(
                isinstance(self.hold_slack, (int, float))
                and math.isfinite(self.hold_slack)
                and self.hold_slack >= 0,
                "hold_slack",
                "must be None or a finite number >= 0",
            )
        need(isinstance(self.awr_normalize, bool), "awr_normalize", "must be a bool")
        need(isinstance(self.seed, int) and self.seed >= 0, "seed", "must be an integer >= 0")
        need(isinstance(self.device, str), "device", "must be a device name such as 'cuda:0'")
        parse_device(self.device)

    @property
    def n_costs(self) -> int:
        """K, the number of cost columns (``len(kappa)``)."""
        return len(self.kappa)

    @property
    def gammas(self) -> tuple[float, ...]:
        """Each agent's discount factor (``agent_gamma``, else ``gamma`` for all)."""
        return self.agent_gamma if self.agent_gamma is not None else (self.gamma,) * self.n_agents

    @property
    def kappas(self) -> tuple[tuple[float, ...], ...]:
        """Each agent's thresholds ``(n_agents, K)`` (``agent_kappa``, else ``kappa``)."""
        if self.agent_kappa is None:
            return (self.kappa,) * self.n_agents
        K = self.n_costs
        return tuple(self.agent_kappa[g * K : (g + 1) * K] for g in range(self.n_agents))

    @property
    def per_agent(self) -> bool:
        """Whether ``agent_gamma`` or ``agent_kappa`` is set."""
        return self.agent_gamma is not None or self.agent_kappa is not None

    @property
    def order(self) -> tuple[int, ...]:
        """The priority order of the costs, resolved (``cost_order`` or ``0..K-1``)."""
        return self.cost_order if self.cost_order is not None else tuple(range(self.n_costs))

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """Names of all fields (for the test that each reaches what it configures)."""
        return tuple(f.name for f in fields(cls))
