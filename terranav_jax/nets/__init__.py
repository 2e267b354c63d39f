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
    load_modules,
    module_param_counts,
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
    "load_modules",
    "module_param_counts",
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
