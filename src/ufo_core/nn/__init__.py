"""Neural-network building blocks shared by the algorithm plugins (FB, TeCH)."""

from ufo_core.nn.critic import critic_td_loss, weighted_aux_reward
from ufo_core.nn.discriminator import Discriminator, discriminator_loss, gradient_penalty
from ufo_core.nn.layers import (
    Block,
    DenseParallel,
    LatentEncoder,
    ParallelLayerNorm,
    ResidualActor,
    ResidualBlock,
    ResidualEnsemble,
    init_weights,
    pessimistic,
    project_z,
    residual_embedding,
    sample_action,
    soft_update,
)
from ufo_core.nn.normalizers import ObsNormalizer, RewardScaler

__all__ = [
    "Block",
    "DenseParallel",
    "Discriminator",
    "LatentEncoder",
    "ObsNormalizer",
    "ParallelLayerNorm",
    "ResidualActor",
    "ResidualBlock",
    "ResidualEnsemble",
    "RewardScaler",
    "critic_td_loss",
    "discriminator_loss",
    "gradient_penalty",
    "init_weights",
    "pessimistic",
    "project_z",
    "residual_embedding",
    "sample_action",
    "soft_update",
    "weighted_aux_reward",
]
