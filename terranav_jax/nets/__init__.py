"""DifeNet multi-modal dueling Q-network (Flax linen), its presets, baselines and helpers."""

from terranav_jax.nets.config import (
    IMAGE_ENCODERS,
    MODALITIES,
    PRESETS,
    VARIANTS,
    NetConfig,
    get_preset,
    get_variant,
)
from terranav_jax.nets.params import (
    count_params,
    freeze_optimizer,
    load_modules,
    module_param_counts,
    stop_frozen_gradients,
    trainable_mask,
)
from terranav_jax.nets.qnet import (
    DuelingPolicy,
    QNetwork,
    STACKED,
    dummy_observation,
    feature_shapes,
    init_params,
    observation_shapes,
    param_shapes,
    q_values,
)

__all__ = [
    "IMAGE_ENCODERS",
    "MODALITIES",
    "PRESETS",
    "VARIANTS",
    "NetConfig",
    "get_preset",
    "get_variant",
    "count_params",
    "freeze_optimizer",
    "load_modules",
    "module_param_counts",
    "stop_frozen_gradients",
    "trainable_mask",
    "DuelingPolicy",
    "QNetwork",
    "STACKED",
    "dummy_observation",
    "feature_shapes",
    "init_params",
    "observation_shapes",
    "param_shapes",
    "q_values",
]
