"""`validate(cfg)`: every check of a run config that can be made without compiling anything.

Each error is one `ConfigError` line naming the key (`stages[i](name).key`)."""

from __future__ import annotations

from pathlib import Path

from terranav_jax.train.checkpoint import stage_dir_has_checkpoint
from terranav_jax.train.config import NAME_RE, NET_MODULES, TRAIN_MODALITIES, ConfigError, RunConfig, StageConfig
from terranav_jax.train.resolve import SENSOR_OF, net_config, resolve_sensors, sensor_config


def _check_same_sensor(cfg: RunConfig, stage: StageConfig, source: StageConfig, module: str, path: str) -> None:
    """A loaded encoder must see what it was trained on: the stage and the stage it loads
    `module` from must resolve the same settings for that module's sensor (e.g. the point
    cloud's `frame` or `box_forward`). Batching knobs (`*_chunk`) may differ."""
    name = SENSOR_OF[module]

    def settings(st):
        resolved = resolve_sensors(cfg, st)
        sub = dict(resolved.get(name) or {})
        return {"preset": resolved.get("preset", cfg.net_preset),
                **{k: v for k, v in sub.items() if not str(k).endswith("chunk")}}

    mine, theirs = settings(stage), settings(source)
    if mine != theirs:
        diff = sorted(k for k in set(mine) | set(theirs) if mine.get(k, "(default)") != theirs.get(k, "(default)"))
        shown = ", ".join(f"{k}: {theirs.get(k, '(default)')!r} there, {mine.get(k, '(default)')!r} here" for k in diff)
        raise ConfigError(f"{path}: stage {source.name!r} trained its {module!r} encoder on other "
                          f"sensors.{name} settings ({shown}); give both stages the same sensors.{name}")


def _positive(path, value, allow_zero=False):
    if value < 0 or (value == 0 and not allow_zero):
        raise ConfigError(f"{path}: must be {'>= 0' if allow_zero else '> 0'}, got {value}")


def validate(cfg: RunConfig, check_sources: bool = True, memory_limit_frac: float = 0.6) -> None:
    """Every value check that can be done without compiling anything."""
    from terranav_jax.env import REWARD_PRESETS, ScenarioError, load_scenario
    from terranav_jax.env.model import ModelSpec

    if cfg.net_preset not in ("paper", "cpu"):
        raise ConfigError(f"net_preset: unknown preset {cfg.net_preset!r}; choose from ['cpu', 'paper']")
    if not NAME_RE.fullmatch(cfg.name or ""):
        raise ConfigError(f"name: must be letters, digits, '_' or '-' (it names the run's folder), got {cfg.name!r}")
    names = [s.name for s in cfg.stages]
    spec = ModelSpec()
    for i, st in enumerate(cfg.stages):
        p = f"stages[{i}]({st.name})"
        if not NAME_RE.fullmatch(st.name or "") or st.name.isdigit():
            raise ConfigError(f"{p}.name: must be letters, digits, '_' or '-', not only digits (it names the stage's "
                              f"folder), got {st.name!r}")
        if names.count(st.name) > 1:
            raise ConfigError(f"{p}.name: stage name {st.name!r} is used twice")
        # task
        try:
            load_scenario(st.scenario, dict(st.scenario_overrides) or None, half_extent=min(spec.half_x, spec.half_y),
                          z_max=spec.z_max, n_cylinders=spec.n_cylinders, n_boxes=spec.n_boxes,
                          cell=2 * spec.half_x / (spec.ncol - 1))
        except ScenarioError as e:
            raise ConfigError(f"{p}.scenario: {e}") from None
        if st.reward not in REWARD_PRESETS:
            raise ConfigError(f"{p}.reward: unknown reward {st.reward!r}; choose from {sorted(REWARD_PRESETS)}")
        bad = [m for m in st.modalities if m not in TRAIN_MODALITIES]
        if bad or "pose" not in st.modalities:
            raise ConfigError(f"{p}.modalities: must include 'pose' and be among {list(TRAIN_MODALITIES)}, "
                              f"got {list(st.modalities)}")
        net_cfg = net_config(cfg, st)
        modules = [m for m in NET_MODULES if m in st.modalities or m == "policy"]
        # numbers
        for key in ("num_envs", "iterations", "chunk_iterations", "batch_size", "updates_per_iteration",
                    "buffer_size", "target_period", "update_every"):
            _positive(f"{p}.{key}", getattr(st, key))
        for key in ("resets_per_step", "learning_starts", "eval_episodes", "eval_every", "checkpoint_every",
                    "max_grad_norm", "eps_decay", "reward_scale", "screen_episodes"):
            _positive(f"{p}.{key}", getattr(st, key), allow_zero=True)
        if st.resets_per_step > st.num_envs:
            raise ConfigError(f"{p}.resets_per_step: at most num_envs ({st.num_envs}), got {st.resets_per_step}")
        if st.select_best and not (st.eval_every and st.eval_episodes):
            raise ConfigError(f"{p}.select_best: needs eval_every > 0 and eval_episodes > 0 (the validation "
                              f"evaluations it selects from), got eval_every={st.eval_every}, "
                              f"eval_episodes={st.eval_episodes}")
        if st.screen_episodes and not st.select_best:
            raise ConfigError(f"{p}.screen_episodes: screens decide which validation evaluations run, so "
                              f"they need select_best: true, got screen_episodes={st.screen_episodes}")
        if st.screen_episodes >= st.eval_episodes > 0:
            raise ConfigError(f"{p}.screen_episodes: a screen must be smaller than a validation "
                              f"(eval_episodes = {st.eval_episodes}), got {st.screen_episodes}")
        if not 0.0 <= st.screen_margin <= 1.0:
            raise ConfigError(f"{p}.screen_margin: must be in [0, 1], got {st.screen_margin}")
        for key in ("iterations", "eval_every", "checkpoint_every"):
            if getattr(st, key) % st.chunk_iterations:
                raise ConfigError(f"{p}.{key}: must be a multiple of chunk_iterations ({st.chunk_iterations}), "
                                  f"got {getattr(st, key)}")
        rows = st.buffer_size // st.num_envs
        if rows < 16:
            raise ConfigError(f"{p}.buffer_size: must hold at least 16 steps per env "
                              f"({16 * st.num_envs} transitions for {st.num_envs} envs), got {st.buffer_size}")
        if st.learning_starts > st.buffer_size:
            raise ConfigError(f"{p}.learning_starts: {st.learning_starts} is more than buffer_size {st.buffer_size}")
        if st.learning_starts >= st.iterations * st.num_envs:
            raise ConfigError(f"{p}.learning_starts: {st.learning_starts} env steps is not less than the stage's "
                              f"{st.iterations * st.num_envs} env steps (iterations x num_envs): it would never learn")
        if st.lr <= 0:
            raise ConfigError(f"{p}.lr: must be > 0, got {st.lr}")
        if st.wheel_contact not in ("mjx", "closest"):
            raise ConfigError(f"{p}.wheel_contact: must be 'mjx' or 'closest', got {st.wheel_contact!r}")
        if st.r_overturn > 0:
            raise ConfigError(f"{p}.r_overturn: a penalty, must be <= 0, got {st.r_overturn}")
        if st.lr_schedule not in ("constant", "linear"):
            raise ConfigError(f"{p}.lr_schedule: must be 'constant' or 'linear', got {st.lr_schedule!r}")
        if not 0.0 <= st.lr_end <= st.lr:
            raise ConfigError(f"{p}.lr_end: must be in [0, lr = {st.lr}], got {st.lr_end}")
        if not 1 <= st.n_step <= 16:
            raise ConfigError(f"{p}.n_step: must be in [1, 16], got {st.n_step}")
        if not 0.0 <= st.gamma < 1.0:
            raise ConfigError(f"{p}.gamma: must be in [0, 1), got {st.gamma}")
        if st.huber_delta <= 0:
            raise ConfigError(f"{p}.huber_delta: must be > 0, got {st.huber_delta}")
        if not 0.0 <= st.eps_min <= st.eps_init <= 1.0:
            raise ConfigError(f"{p}.eps_init/eps_min: need 0 <= eps_min <= eps_init <= 1, got "
                              f"eps_init={st.eps_init}, eps_min={st.eps_min}")
        if st.target_update not in ("period", "polyak"):
            raise ConfigError(f"{p}.target_update: must be 'period' or 'polyak', got {st.target_update!r}")
        if not 0.0 < st.tau <= 1.0:
            raise ConfigError(f"{p}.tau: must be in (0, 1], got {st.tau}")
        if st.restarts < 1:
            raise ConfigError(f"{p}.restarts: must be >= 1, got {st.restarts}")
        if st.restarts > 1 and not st.select_best:
            raise ConfigError(f"{p}.restarts: {st.restarts} restarts need select_best: true (and eval_every > 0) "
                              "to choose between them")
        if st.buffer_dtype not in ("float16", "bfloat16", "float32"):
            raise ConfigError(f"{p}.buffer_dtype: must be float16, bfloat16 or float32, got {st.buffer_dtype!r}")
        if not 0.0 <= st.success_bar <= 1.0:
            raise ConfigError(f"{p}.success_bar: must be in [0, 1], got {st.success_bar}")
        # memory of the replay buffer
        from terranav_jax.train.dqn import replay_row
        from terranav_jax.train.replay import bytes_per_transition

        need = bytes_per_transition(*replay_row(net_cfg, st.freeze, st.buffer_dtype)) * rows * st.num_envs
        total = _physical_memory()
        if total and need > memory_limit_frac * total:
            raise ConfigError(f"{p}.buffer_size: {st.buffer_size} transitions need {need / 2**30:.1f} GiB, "
                              f"more than {memory_limit_frac:.0%} of this machine's {total / 2**30:.1f} GiB")
        # modal separation
        for m in st.freeze:
            if m not in modules:
                raise ConfigError(f"{p}.freeze: module {m!r} is not in this stage's network (modules: {modules})")
            if m not in st.load:
                raise ConfigError(f"{p}.freeze: module {m!r} is frozen but not loaded (add load.{m}: <source>)")
        if set(st.freeze) == set(modules):
            raise ConfigError(f"{p}.freeze: every module is frozen; nothing would train")
        for m, src in st.load.items():
            if m not in modules:
                raise ConfigError(f"{p}.load.{m}: module {m!r} is not in this stage's network (modules: {modules})")
            if not isinstance(src, str) or not src:
                raise ConfigError(f"{p}.load.{m}: expected an earlier stage name or a stage directory, got {src!r}")
            if src in names:
                j = names.index(src)
                if j >= i:
                    raise ConfigError(f"{p}.load.{m}: stage {src!r} does not run before this one")
                if m != "policy" and m not in cfg.stages[j].modalities:
                    raise ConfigError(f"{p}.load.{m}: stage {src!r} has no {m!r} module "
                                      f"(its modalities: {list(cfg.stages[j].modalities)})")
                if m in SENSOR_OF:
                    _check_same_sensor(cfg, st, cfg.stages[j], m, f"{p}.load.{m}")
                if m == "policy" and cfg.stages[j].lattice_reading != st.lattice_reading:
                    raise ConfigError(f"{p}.load.policy: stage {src!r} has other actions (lattice_reading "
                                      f"{cfg.stages[j].lattice_reading!r}, here {st.lattice_reading!r}); its Q head "
                                      f"cannot be loaded")
            elif check_sources:
                path = Path(src)
                if not stage_dir_has_checkpoint(path):
                    raise ConfigError(
                        f"{p}.load.{m}: no checkpoint at {str(path)!r} (expected a stage directory "
                        f"<run>/<stage> with checkpoints/; train that stage first, or set "
                        f"stages.{st.name}.load.{m}=PATH)")
        if len(set(st.modalities) - {"pose"}) > 0:
            sensor_config(tuple(m for m in st.modalities if m != "pose"), st.sensors)


def _physical_memory() -> int:
    try:
        import os

        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):  # pragma: no cover
        return 0
