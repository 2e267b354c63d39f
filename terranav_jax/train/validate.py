"""`validate(cfg)`: every check of a run config that can be made without compiling anything.

Each error is one `ConfigError` line naming the key (`stages[i](name).key`)."""

from __future__ import annotations

from pathlib import Path

from terranav_jax.train.checkpoint import stage_dir_has_checkpoint
from terranav_jax.train.config import NAME_RE, NET_MODULES, ConfigError, RunConfig, StageConfig
from terranav_jax.train.resolve import SENSOR_OF, net_config, resolve_sensors, sensor_config


def _check_same_sensor(cfg: RunConfig, stage: StageConfig, source_cfg: RunConfig, source: StageConfig,
                       module: str, path: str) -> None:
    """A loaded encoder must see what it was trained on: the stage and the stage it loads
    `module` from must resolve the same settings for that module's sensor (e.g. the point
    cloud's `frame` or `box_forward`). Batching knobs (`*_chunk`) may differ."""
    name = SENSOR_OF[module]

    def settings(run, st):
        resolved = resolve_sensors(run, st)
        sub = dict(resolved.get(name) or {})
        return {"preset": resolved.get("preset", run.net_preset),
                **{k: v for k, v in sub.items() if not str(k).endswith("chunk")}}

    mine, theirs = settings(cfg, stage), settings(source_cfg, source)
    if mine != theirs:
        diff = sorted(k for k in set(mine) | set(theirs) if mine.get(k, "(default)") != theirs.get(k, "(default)"))
        shown = ", ".join(f"{k}: {theirs.get(k, '(default)')!r} there, {mine.get(k, '(default)')!r} here" for k in diff)
        raise ConfigError(f"{path}: stage {source.name!r} trained its {module!r} encoder on other "
                          f"sensors.{name} settings ({shown}); give both stages the same sensors.{name}")


def _check_source(key: str, module: str, cfg: RunConfig, stage: StageConfig, source_cfg: RunConfig,
                  source: StageConfig) -> None:
    """What a stage may load `module` from: a stage that has it, trained on the same sensor
    settings, the same goal distance range (pose, policy) and the same actions held for the same
    control period (policy: its Q values are returns of an action held control_dt seconds)."""
    task, theirs = stage.task, source.task
    if module != "policy" and module not in theirs.modalities:
        raise ConfigError(f"{key}: stage {source.name!r} has no {module!r} module "
                          f"(its modalities: {list(theirs.modalities)})")
    if module in SENSOR_OF:
        _check_same_sensor(cfg, stage, source_cfg, source, module, key)
    if module in ("pose", "policy") and theirs.goal_range != task.goal_range:
        raise ConfigError(f"{key}: stage {source.name!r} saw the goal distance up to goal_range "
                          f"{theirs.goal_range}, here {task.goal_range}; give both stages the same goal_range")
    if module == "policy" and theirs.lattice_reading != task.lattice_reading:
        raise ConfigError(f"{key}: stage {source.name!r} has other actions (lattice_reading "
                          f"{theirs.lattice_reading!r}, here {task.lattice_reading!r}); its Q head cannot be loaded")
    if module == "policy" and abs(theirs.control_dt - task.control_dt) > 1e-9:
        raise ConfigError(f"{key}: stage {source.name!r} acted every control_dt {theirs.control_dt} s, here "
                          f"{task.control_dt} s; a policy loads only into a stage with the same control period")
    if module == "policy":
        norm_there, norm_here = net_config(source_cfg, source).layer_norm, net_config(cfg, stage).layer_norm
        if norm_there != norm_here:
            raise ConfigError(f"{key}: stage {source.name!r} has net.layer_norm {norm_there}, here {norm_here}; "
                              f"a policy loads only into a network with the same setting")


def _source_stage(path: Path) -> tuple[RunConfig, StageConfig] | None:
    """The run config and stage of a stage directory outside this run (`<run>/<stage>` or
    `<run>/<stage>/restart_<k>`, a model folder too), from the run's config.yaml; None when there
    is none to read (a bare checkpoint folder: nothing to check it against)."""
    from terranav_jax.train.rundir import read_config

    for stage_dir in (path, path.parent):
        if (stage_dir.parent / "config.yaml").exists():
            source_cfg = read_config(stage_dir.parent)
            for source in source_cfg.stages:
                if source.name == stage_dir.name:
                    return source_cfg, source
            return None
    return None


def validate(cfg: RunConfig, check_sources: bool = True, memory_limit_frac: float = 0.6) -> None:
    """Every value check that can be done without compiling anything: each section's own
    (`StageConfig.check`), then those across sections and stages."""
    from terranav_jax.env import ScenarioError, load_scenario, terms_for
    from terranav_jax.env.model import ModelSpec

    if cfg.net_preset not in ("paper", "cpu"):
        raise ConfigError(f"net_preset: unknown preset {cfg.net_preset!r}; choose from ['cpu', 'paper']")
    if not NAME_RE.fullmatch(cfg.name or ""):
        raise ConfigError(f"name: must be letters, digits, '_' or '-' (it names the run's folder), got {cfg.name!r}")
    if cfg.concurrent_stages < 1:
        raise ConfigError(f"concurrent_stages: must be >= 1, got {cfg.concurrent_stages}")
    names = [s.name for s in cfg.stages]
    spec = ModelSpec()
    for i, st in enumerate(cfg.stages):
        p = f"stages[{i}]({st.name})"
        if not NAME_RE.fullmatch(st.name or "") or st.name.isdigit():
            raise ConfigError(f"{p}.name: must be letters, digits, '_' or '-', not only digits (it names the stage's "
                              f"folder), got {st.name!r}")
        if names.count(st.name) > 1:
            raise ConfigError(f"{p}.name: stage name {st.name!r} is used twice")
        st.check(p)
        task, col, learner, sel = st.task, st.collection, st.learner, st.selection
        try:
            load_scenario(task.scenario, dict(task.scenario_overrides) or None,
                          half_extent=min(spec.half_x, spec.half_y), z_max=spec.z_max, n_cylinders=spec.n_cylinders,
                          n_boxes=spec.n_boxes, cell=2 * spec.half_x / (spec.ncol - 1))
        except ScenarioError as e:
            raise ConfigError(f"{p}.task.scenario: {e}") from None
        try:
            terms_for(task.reward)
        except ValueError as e:
            raise ConfigError(f"{p}.task.reward: {e}") from None
        net_cfg = net_config(cfg, st)
        modules = [m for m in NET_MODULES if m in task.modalities or m == "policy"]
        # across sections
        if sel.eval_every % col.chunk_iterations:
            raise ConfigError(f"{p}.selection.eval_every: must be a multiple of collection.chunk_iterations "
                              f"({col.chunk_iterations}), got {sel.eval_every}")
        if learner.mirror > 0:
            _check_mirror(p, st)
        if learner.algorithm == "pqn":  # no replay: the rollout is the data (train/pqn.py)
            _check_pqn(p, st)
        else:
            _check_replay(p, st, net_cfg, memory_limit_frac)
        # modal separation
        load, freeze = st.transfer.load, st.transfer.freeze
        for m in freeze:
            if m not in modules:
                raise ConfigError(f"{p}.transfer.freeze: module {m!r} is not in this stage's network (modules: "
                                  f"{modules})")
            if m not in load:
                raise ConfigError(f"{p}.transfer.freeze: module {m!r} is frozen but not loaded (add "
                                  f"transfer.load.{m}: <source>)")
        if set(freeze) == set(modules):
            raise ConfigError(f"{p}.transfer.freeze: every module is frozen; nothing would train")
        sources = [(m, src) for m, srcs in load.items() for src in dict.fromkeys(srcs if isinstance(srcs, list) else [srcs])]
        for m, src in sources:  # every restart's source (a per-restart list names one each)
            if m not in modules:
                raise ConfigError(f"{p}.transfer.load.{m}: module {m!r} is not in this stage's network (modules: "
                                  f"{modules})")
            if src in names:
                j = names.index(src)
                if j >= i:
                    raise ConfigError(f"{p}.transfer.load.{m}: stage {src!r} does not run before this one")
                _check_source(f"{p}.transfer.load.{m}", m, cfg, st, cfg, cfg.stages[j])
            elif check_sources:
                path = Path(src)
                if not stage_dir_has_checkpoint(path):
                    raise ConfigError(
                        f"{p}.transfer.load.{m}: no checkpoint at {str(path)!r} (expected a stage directory "
                        f"<run>/<stage> with checkpoints/; train that stage first, or set "
                        f"stages.{st.name}.transfer.load.{m}=PATH)")
                found = _source_stage(path)
                if found is not None:
                    _check_source(f"{p}.transfer.load.{m}", m, cfg, st, *found)
        if len(set(task.modalities) - {"pose"}) > 0:
            sensor_config(tuple(m for m in task.modalities if m != "pose"), st.sensors)
            _check_sensor_sizes(p, cfg, st, net_cfg)


def _check_sensor_sizes(p: str, cfg: RunConfig, st: StageConfig, net_cfg) -> None:
    """The env's sensors must give the network's input sizes (the replay and the encoders are
    sized by the network): an explicit `sensors` size that differs from the net's is an error;
    the sensors follow the net when left unset (resolve.resolve_sensors)."""
    sensed = tuple(m for m in st.task.modalities if m in SENSOR_OF)
    sensors = sensor_config(sensed, resolve_sensors(cfg, st))
    wanted = {"image": ("depth", {"height": net_cfg.image_size[0], "width": net_cfg.image_size[1]}, "image_size"),
              "rgb": ("rgb", {"height": net_cfg.image_size[0], "width": net_cfg.image_size[1]}, "image_size"),
              "point": ("points", {"n_points": net_cfg.num_points}, "num_points"),
              "laser": ("laser", {"n_beams": net_cfg.num_beams}, "num_beams")}
    for m in sensed:
        name, sizes, net_key = wanted[m]
        for k, v in sizes.items():
            got = getattr(getattr(sensors, name), k)
            if got != v:
                raise ConfigError(f"{p}.sensors.{name}.{k}: {got}, but the network reads net.{net_key} = "
                                  f"{getattr(net_cfg, net_key)!r}; set net.{net_key} and leave sensors.{name}.{k} "
                                  f"unset (the sensors follow the network) or equal to it")


def _physical_memory() -> int:
    try:
        import os

        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):  # pragma: no cover
        return 0


def _check_replay(p: str, st, net_cfg, memory_limit_frac: float) -> None:
    """The DQN learner's replay: its size against the envs, learning_starts and the memory."""
    col, learner = st.collection, st.learner
    rows = st.replay.buffer_size // col.num_envs
    if rows < 16:
        raise ConfigError(f"{p}.replay.buffer_size: must hold at least 16 steps per env "
                          f"({16 * col.num_envs} transitions for {col.num_envs} envs), got {st.replay.buffer_size}")
    if learner.learning_starts > st.replay.buffer_size:
        raise ConfigError(f"{p}.learner.learning_starts: {learner.learning_starts} is more than "
                          f"replay.buffer_size {st.replay.buffer_size}")
    if learner.learning_starts >= col.iterations * col.num_envs:
        raise ConfigError(f"{p}.learner.learning_starts: {learner.learning_starts} env steps is not less than the "
                          f"stage's {col.iterations * col.num_envs} env steps (iterations x num_envs): it would "
                          f"never learn")
    # memory of the replay buffer
    from terranav_jax.train.dqn import replay_row
    from terranav_jax.train.replay import bytes_per_transition

    need = bytes_per_transition(*replay_row(net_cfg, st.transfer.freeze, st.replay.buffer_dtype,
                                            learner.mirror > 0)) * rows * col.num_envs
    total = _physical_memory()
    if total and need > memory_limit_frac * total:
        raise ConfigError(f"{p}.replay.buffer_size: {st.replay.buffer_size} transitions need {need / 2**30:.1f} "
                          f"GiB, more than {memory_limit_frac:.0%} of this machine's {total / 2**30:.1f} GiB")


def _check_mirror(p: str, st) -> None:
    """Mirrored transitions need the replay learner and an action set with every mirror image."""
    from terranav_jax.actions import LatticeConfig, lattice_actions
    from terranav_jax.mirror import mirror_permutation

    if st.learner.algorithm != "dqn":
        raise ConfigError(f"{p}.learner.mirror: mirrored transitions need the replay learner (algorithm: dqn), "
                          f"got algorithm {st.learner.algorithm!r}")
    try:
        mirror_permutation(lattice_actions(LatticeConfig(reading=st.task.lattice_reading)))
    except ValueError as e:
        raise ConfigError(f"{p}.learner.mirror: {e} (task.lattice_reading {st.task.lattice_reading!r})") from None


def _check_pqn(p: str, st) -> None:
    col, learner = st.collection, st.learner
    if col.chunk_iterations % learner.rollout_length:
        raise ConfigError(f"{p}.learner.rollout_length: collection.chunk_iterations ({col.chunk_iterations}) must be a "
                          f"multiple of it (a chunk is whole rollouts), got {learner.rollout_length}")
    samples = learner.rollout_length * col.num_envs
    if samples % learner.minibatches:
        raise ConfigError(f"{p}.learner.minibatches: must divide rollout_length x num_envs ({samples}), "
                          f"got {learner.minibatches}")
