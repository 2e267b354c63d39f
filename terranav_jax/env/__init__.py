"""Environment: `make_env(scenario, overrides)` -> UGVEnv with pure `reset(key)` / `step(state, a)`.

`reset` and `step` act on one env; batch with `jax.vmap(env.reset)(keys)` and
`jax.vmap(env.step)(states, actions)`.
"""

from __future__ import annotations


from terranav_jax.env.model import ModelSpec
from terranav_jax.env.rewards import PRESETS as REWARD_PRESETS, RewardConfig, terms_for
from terranav_jax.env.scenario import Scenario, ScenarioError, load_scenario, shipped_scenarios
from terranav_jax.env.ugv_env import DriveConfig, EnvConfig, State, UGVEnv


def make_env(scenario: str | Scenario = "rugged_obstacle", overrides: dict | None = None,
             config: EnvConfig | None = None) -> UGVEnv:
    """A scenario name or YAML path (plus {dotted.key: value} overrides), and an EnvConfig."""
    config = config or EnvConfig()
    spec = config.model
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario, overrides, half_extent=min(spec.half_x, spec.half_y),
                                 z_max=spec.z_max, n_cylinders=spec.n_cylinders, n_boxes=spec.n_boxes,
                                 cell=2 * spec.half_x / (spec.ncol - 1))
    return UGVEnv(scenario, config)


__all__ = ["make_env", "UGVEnv", "EnvConfig", "DriveConfig", "RewardConfig", "REWARD_PRESETS", "terms_for",
           "ModelSpec", "State", "Scenario", "ScenarioError", "load_scenario", "shipped_scenarios"]
