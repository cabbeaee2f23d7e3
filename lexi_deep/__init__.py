"""lexi_deep: LexiSafe and its baselines in PyTorch."""

from .buffer import Batch, ReplayBuffer, safe_trajectory_mask, trajectory_ids
from .config import LOSS_VARIANTS, SCHEDULES, LexiSafeConfig, episodic_to_value_threshold
from .evaluation import (
    RolloutEvaluation,
    TabularEvaluation,
    evaluate_gym,
    evaluate_tabular,
    mean_and_se,
    policy_table,
)
from .losses import (
    awr_loss,
    awr_weight,
    cost_phase_policy_loss,
    expectile_loss,
    lagrange_update,
    reward_phase_policy_loss,
    smooth_cost_estimate,
    td_loss,
)
from .networks import (
    CategoricalPolicy,
    Critics,
    EnsembleLinear,
    EnsembleMLP,
    GaussianPolicy,
    soft_update,
)
from .perf import lexisafe_step_matmul_flops, retain_freed_memory
from .trainers import (
    ALGORITHMS,
    BCTrainer,
    IQLTrainer,
    LexiSafeTrainer,
    NonFiniteLossError,
    WeightedIQLTrainer,
    build_policy,
    build_trainer,
)
from .training import TrainResult, load_checkpoint, sampling_generator, save_checkpoint, train

__all__ = [
    "ALGORITHMS",
    "LOSS_VARIANTS",
    "SCHEDULES",
    "Batch",
    "BCTrainer",
    "CategoricalPolicy",
    "Critics",
    "EnsembleLinear",
    "EnsembleMLP",
    "GaussianPolicy",
    "IQLTrainer",
    "LexiSafeConfig",
    "LexiSafeTrainer",
    "NonFiniteLossError",
    "ReplayBuffer",
    "RolloutEvaluation",
    "TabularEvaluation",
    "TrainResult",
    "WeightedIQLTrainer",
    "awr_loss",
    "awr_weight",
    "build_policy",
    "build_trainer",
    "cost_phase_policy_loss",
    "episodic_to_value_threshold",
    "evaluate_gym",
    "evaluate_tabular",
    "expectile_loss",
    "lagrange_update",
    "lexisafe_step_matmul_flops",
    "mean_and_se",
    "load_checkpoint",
    "policy_table",
    "retain_freed_memory",
    "reward_phase_policy_loss",
    "safe_trajectory_mask",
    "sampling_generator",
    "save_checkpoint",
    "smooth_cost_estimate",
    "soft_update",
    "td_loss",
    "train",
    "trajectory_ids",
]
