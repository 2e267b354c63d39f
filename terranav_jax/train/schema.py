"""The training config's types: a run of stages, each stage in typed sections that check
their own values (`train/config.py` reads them from YAML; `validate.py` checks across
sections and stages)."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]
CONFIG_DIR = REPO_ROOT / "configs"
DEFAULT_CONFIG = CONFIG_DIR / "curriculum.yaml"
NET_MODULES = ("pose", "image", "point", "laser", "rgb", "policy")
TRAIN_MODALITIES = ("pose", "image", "point", "laser", "rgb")  # laser / rgb: the Table VII baselines


NAME_RE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_-]*")  # run and stage names: folder names, never '.' or '..'


class ConfigError(ValueError):
    """A training config or override is invalid; the message names the key."""


def _positive(path: str, value, allow_zero: bool = False) -> None:
    if value < 0 or (value == 0 and not allow_zero):
        raise ConfigError(f"{path}: must be {'>= 0' if allow_zero else '> 0'}, got {value}")


def _one_of(path: str, value, choices) -> None:
    if value not in choices:
        names = [repr(c) for c in choices]
        raise ConfigError(f"{path}: must be {', '.join(names[:-1])} or {names[-1]}, got {value!r}")


def _within(path: str, value, lo, hi, hi_open: bool = False) -> None:
    if not (lo <= value < hi if hi_open else lo <= value <= hi):
        raise ConfigError(f"{path}: must be in [{lo:g}, {hi:g}{')' if hi_open else ']'}, got {value}")


@dataclasses.dataclass(frozen=True)
class TaskConfig:
    """What the stage learns: the scene, the reward (Table II), what the network sees, the vehicle."""

    scenario: str = "flat_open"  # a shipped scenario name or a YAML path
    scenario_overrides: dict = dataclasses.field(default_factory=dict)  # {dotted.key: value}
    modalities: tuple[str, ...] = ("pose",)
    reward: str = "R1"  # R1 / R2 / R3 / R, optionally + terms: "R3+col" (env.terms_for)
    r_goal: float = 500.0  # eq. 10: 500 in the pose stage, 1000 later
    r_overturn: float = 0.0  # terminal overturn penalty (0 = the paper's reward; RewardConfig)
    r_pit: float = 0.0  # scale of the shaping away from pits (0 = the paper's reward; RewardConfig)
    pit_far: float = 3.0  # the pit shaping acts within this distance (m) of a pit's rim
    wheel_contact: str = "mjx2"  # MJX wheel-terrain collider: "mjx2", "mjx" or "closest" (EnvConfig)
    lattice_reading: str = "fastest_first"  # or "simultaneous", Algorithm 1 as written (actions.py)
    goal_range: float = 0.0  # the pose observation's goal distance reads at most this (m); 0 = unlimited
    control_dt: float = 0.1  # seconds an action is held (a multiple of the physics timestep, 0.02 s)

    def check(self, p: str) -> None:
        bad = [m for m in self.modalities if m not in TRAIN_MODALITIES]
        if bad or "pose" not in self.modalities:
            raise ConfigError(f"{p}.modalities: must include 'pose' and be among {list(TRAIN_MODALITIES)}, "
                              f"got {list(self.modalities)}")
        if self.r_overturn > 0:
            raise ConfigError(f"{p}.r_overturn: a penalty, must be <= 0, got {self.r_overturn}")
        if self.r_pit < 0:
            raise ConfigError(f"{p}.r_pit: a scale, must be >= 0, got {self.r_pit}")
        if not 0.0 < self.pit_far <= 10.0:
            raise ConfigError(f"{p}.pit_far: metres in (0, 10], got {self.pit_far}")
        _one_of(f"{p}.wheel_contact", self.wheel_contact, ("mjx", "mjx2", "closest"))
        steps = self.control_dt / 0.02
        if not (0.02 - 1e-9 <= self.control_dt <= 1.0 and abs(steps - round(steps)) < 1e-6):
            raise ConfigError(f"{p}.control_dt: seconds in [0.02, 1], a multiple of the physics timestep 0.02, "
                              f"got {self.control_dt}")
        if not 0.0 <= self.goal_range <= 1e3:
            raise ConfigError(f"{p}.goal_range: metres in [0, 1000] (0 = unlimited), got {self.goal_range}")


@dataclasses.dataclass(frozen=True)
class TransferConfig:
    """Modal separation: modules loaded from earlier stages, and which of them do not train."""

    # module -> an earlier stage's name or a stage directory; or a list of them, one per restart
    # (restart r loads entry r: restarts that start from different earlier policies)
    load: dict = dataclasses.field(default_factory=dict)
    freeze: tuple[str, ...] = ()  # modules whose parameters do not train

    def check(self, p: str) -> None:
        for m, src in self.load.items():
            for s in (src if isinstance(src, list) and src else [src]):
                if not isinstance(s, str) or not s:
                    raise ConfigError(f"{p}.load.{m}: expected an earlier stage name or a stage directory (or a "
                                      f"list of them, one per restart), got {src!r}")

    def for_restart(self, restart: int) -> "TransferConfig":
        """The transfer of one restart: each per-restart list read at `restart`."""
        return dataclasses.replace(self, load={m: src[restart] if isinstance(src, list) else src
                                               for m, src in self.load.items()})


@dataclasses.dataclass(frozen=True)
class CollectionConfig:
    """How experience is gathered: the batch of envs, the stage's length, epsilon-greedy."""

    num_envs: int = 32
    resets_per_step: int = 0  # VecEnv reset slots per step; 0 = its default (num_envs / 8)
    iterations: int = 1500  # vectorised env steps (each is num_envs env steps)
    chunk_iterations: int = 250  # iterations per jitted call (host logs/checkpoints between)
    checkpoint_every: int = 500  # iterations between checkpoints (also at the end and on Ctrl-C)
    eps_init: float = 0.6
    eps_min: float = 0.1
    eps_decay: float = 1e-4  # per env step, times (eps_init - eps_min)

    def check(self, p: str) -> None:
        for key in ("num_envs", "iterations", "chunk_iterations"):
            _positive(f"{p}.{key}", getattr(self, key))
        for key in ("resets_per_step", "checkpoint_every", "eps_decay"):
            _positive(f"{p}.{key}", getattr(self, key), allow_zero=True)
        if self.resets_per_step > self.num_envs:
            raise ConfigError(f"{p}.resets_per_step: at most num_envs ({self.num_envs}), got {self.resets_per_step}")
        for key in ("iterations", "checkpoint_every"):
            if getattr(self, key) % self.chunk_iterations:
                raise ConfigError(f"{p}.{key}: must be a multiple of chunk_iterations ({self.chunk_iterations}), "
                                  f"got {getattr(self, key)}")
        if not 0.0 <= self.eps_min <= self.eps_init <= 1.0:
            raise ConfigError(f"{p}.eps_init/eps_min: need 0 <= eps_min <= eps_init <= 1, got "
                              f"eps_init={self.eps_init}, eps_min={self.eps_min}")


@dataclasses.dataclass(frozen=True)
class LearnerConfig:
    """The learner: the dueling double DQN with replay (Table III; `algorithm: dqn`, the default)
    or PQN (`algorithm: pqn`, train/pqn.py: lambda-returns over each rollout of every env, no
    replay, no target network). Keys a learner does not use are ignored by it."""

    algorithm: str = "dqn"  # 'dqn' (train/dqn.py) or 'pqn' (train/pqn.py)
    batch_size: int = 1024  # 1024 pose stage, 32 image/point stages
    updates_per_iteration: int = 1  # gradient steps per update round
    update_every: int = 1  # iterations between update rounds
    learning_starts: int = 2000  # env steps stored before the first update
    lr: float = 1e-3
    # 'constant' (Table III) or 'linear': lr falls linearly to lr_end over the stage's
    # gradient steps (a stabiliser for the greedy policy late in a stage; our addition)
    lr_schedule: str = "constant"
    lr_end: float = 1e-4
    gamma: float = 0.9
    n_step: int = 1  # n-step returns (1 = the paper's one-step target); see replay.py
    double_dqn: bool = True
    huber_delta: float = 1.0
    max_grad_norm: float = 10.0  # 0 = no clipping
    reward_scale: float = 0.1  # rewards are multiplied by this before learning (logs are raw)
    target_update: str = "period"  # 'period' (hard copy) or 'polyak'
    target_period: int = 50  # gradient steps between hard copies
    tau: float = 0.005  # Polyak rate per gradient step
    # probability that a sampled transition is replaced by its left-right mirror image (the
    # task's symmetry, terranav_jax/mirror.py; 0 = off, 0.5 = a symmetric data set; our addition)
    mirror: float = 0.0
    # PQN only: a rollout of `rollout_length` iterations of every env, then `epochs` passes over
    # its rollout_length x num_envs transitions in `minibatches` gradient steps each, toward
    # lambda-returns with `td_lambda` (0: one-step targets, 1: Monte Carlo returns)
    rollout_length: int = 16
    td_lambda: float = 0.65
    epochs: int = 2
    minibatches: int = 4

    def check(self, p: str) -> None:
        _one_of(f"{p}.algorithm", self.algorithm, ("dqn", "pqn"))
        for key in ("batch_size", "updates_per_iteration", "update_every", "target_period", "rollout_length",
                    "epochs", "minibatches"):
            _positive(f"{p}.{key}", getattr(self, key))
        for key in ("learning_starts", "max_grad_norm", "reward_scale"):
            _positive(f"{p}.{key}", getattr(self, key), allow_zero=True)
        if self.lr <= 0:
            raise ConfigError(f"{p}.lr: must be > 0, got {self.lr}")
        _one_of(f"{p}.lr_schedule", self.lr_schedule, ("constant", "linear"))
        if not 0.0 <= self.lr_end <= self.lr:
            raise ConfigError(f"{p}.lr_end: must be in [0, lr = {self.lr}], got {self.lr_end}")
        _within(f"{p}.n_step", self.n_step, 1, 16)
        _within(f"{p}.gamma", self.gamma, 0.0, 1.0, hi_open=True)
        if self.huber_delta <= 0:
            raise ConfigError(f"{p}.huber_delta: must be > 0, got {self.huber_delta}")
        _one_of(f"{p}.target_update", self.target_update, ("period", "polyak"))
        if not 0.0 < self.tau <= 1.0:
            raise ConfigError(f"{p}.tau: must be in (0, 1], got {self.tau}")
        _within(f"{p}.td_lambda", self.td_lambda, 0.0, 1.0)
        _within(f"{p}.mirror", self.mirror, 0.0, 1.0)


@dataclasses.dataclass(frozen=True)
class ReplayConfig:
    """The uniform replay buffer (train/replay.py)."""

    buffer_size: int = 200_000  # transitions
    buffer_dtype: str = "float16"  # storage of depth / points (pose is float32)

    def check(self, p: str) -> None:
        _positive(f"{p}.buffer_size", self.buffer_size)
        _one_of(f"{p}.buffer_dtype", self.buffer_dtype, ("float16", "bfloat16", "float32"))


@dataclasses.dataclass(frozen=True)
class SelectionConfig:
    """Greedy evaluations, the model kept, restarts, and the bar the test is read against.

    With eval_every, the evaluations during training run on VALIDATION episodes (their own
    key), and select_best makes the parameters of the best one (success rate, then mean
    return) the stage's result: the final checkpoint (what later stages load) and the final
    evaluation, which runs on the separate test episodes (DQN's greedy success oscillates from
    chunk to chunk; this keeps the peak). Screening (our addition): each validation first runs
    on `screen_episodes` separate SCREENING episodes, and the full validation runs only when
    the screen's success rate is at least the best validation so far minus `screen_margin`, and
    at least `screen_floor` (our addition: parameters that fail most of a screen are not worth
    a validation). The stage's last parameters are an evaluation point like the others: screened,
    then validated if the screen passes, or validated whole when nothing was kept before them, so
    a stage always has a result.
    With `screen_in_validation` (our addition) the screen's episodes are the validation's first
    `screen_episodes` instead of episodes of their own, so a validation after a screen runs only
    the rest and pools both: the same validation, without running the screen's episodes twice.
    Decided early (`stop_decided`, our addition): a screen stops as soon as it can no longer
    pass, and a validation as soon as it can no longer reach the best's success rate (fewer
    successes left possible than needed, `selection.fewest_successes`); the parameters kept are
    the same as with every episode run, and such a row of evals.csv counts the episodes that
    finished (mostly the short ones, failures: its success_rate is theirs) and gives the bounds
    of the whole evaluation's success rate (success_min, success_max). Restarts (our addition): the stage trains this many times from the same start with other
    training keys and keeps the restart best on the shared validation (run.run_restarts);
    `concurrent_restarts` of them run side by side in threads of one process (the same results
    as one after another: each restart depends only on its own key and start). Stopping at a
    bar (`stop_at`, our addition; 0 = off): the stage ends at the first validation whose
    success rate reaches stop_at, and its restarts end together at that iteration
    (selection.BarStop: the same iteration whatever the threads' timing, so they must all run
    side by side); the parameters kept are those a longer stage would have kept whenever no
    later validation would have beaten them."""

    eval_episodes: int = 100  # at the end of the stage; 0 = none
    eval_every: int = 0  # iterations between evaluations during training; 0 = only at the end
    select_best: bool = False
    screen_episodes: int = 0  # 0 = no screen: every evaluation is a full validation
    screen_margin: float = 0.15
    screen_floor: float = 0.0  # no validation after a screen below this success rate (no screens: unused)
    screen_in_validation: bool = False  # the screen is the validation's first episodes (False: its own)
    stop_decided: bool = True  # screens and validations stop once their outcome is decided
    restarts: int = 1
    concurrent_restarts: int = 2  # restarts training at once (a 32-env stage keeps about one core busy)
    success_bar: float = 0.0  # the bar for this stage, reported against the test evaluation
    stop_at: float = 0.0  # the stage ends at the first validation with at least this success rate; 0 = off

    def check(self, p: str) -> None:
        for key in ("eval_episodes", "eval_every", "screen_episodes"):
            _positive(f"{p}.{key}", getattr(self, key), allow_zero=True)
        if self.select_best and not (self.eval_every and self.eval_episodes):
            raise ConfigError(f"{p}.select_best: needs eval_every > 0 and eval_episodes > 0 (the validation "
                              f"evaluations it selects from), got eval_every={self.eval_every}, "
                              f"eval_episodes={self.eval_episodes}")
        if self.screen_episodes and not self.select_best:
            raise ConfigError(f"{p}.screen_episodes: screens decide which validation evaluations run, so "
                              f"they need select_best: true, got screen_episodes={self.screen_episodes}")
        if self.screen_episodes >= self.eval_episodes > 0:
            raise ConfigError(f"{p}.screen_episodes: a screen must be smaller than a validation "
                              f"(eval_episodes = {self.eval_episodes}), got {self.screen_episodes}")
        if not isinstance(self.screen_in_validation, bool):
            raise ConfigError(f"{p}.screen_in_validation: true or false, got {self.screen_in_validation!r}")
        _within(f"{p}.screen_margin", self.screen_margin, 0.0, 1.0)
        _within(f"{p}.screen_floor", self.screen_floor, 0.0, 1.0)
        if self.restarts < 1:
            raise ConfigError(f"{p}.restarts: must be >= 1, got {self.restarts}")
        if self.concurrent_restarts < 1:
            raise ConfigError(f"{p}.concurrent_restarts: must be >= 1, got {self.concurrent_restarts}")
        if self.restarts > 1 and not self.select_best:
            raise ConfigError(f"{p}.restarts: {self.restarts} restarts need select_best: true (and eval_every > 0) "
                              "to choose between them")
        _within(f"{p}.success_bar", self.success_bar, 0.0, 1.0)
        _within(f"{p}.stop_at", self.stop_at, 0.0, 1.0)
        if self.stop_at and not self.select_best:
            raise ConfigError(f"{p}.stop_at: stopping at a validation needs select_best: true (and eval_every > 0), "
                              f"got stop_at={self.stop_at}")
        if self.stop_at and self.concurrent_restarts < self.restarts:
            raise ConfigError(f"{p}.stop_at: the restarts stop together, so all {self.restarts} must train side by "
                              f"side (concurrent_restarts >= restarts, or stop_at: 0), got concurrent_restarts={self.concurrent_restarts}")


SECTIONS = {"task": TaskConfig, "transfer": TransferConfig, "collection": CollectionConfig,
            "learner": LearnerConfig, "replay": ReplayConfig, "selection": SelectionConfig}


@dataclasses.dataclass(frozen=True)
class StageConfig:
    """One training stage (one row of Table II), in sections. Defaults are the pose stage's."""

    name: str = "stage"
    task: TaskConfig = dataclasses.field(default_factory=TaskConfig)
    transfer: TransferConfig = dataclasses.field(default_factory=TransferConfig)
    collection: CollectionConfig = dataclasses.field(default_factory=CollectionConfig)
    learner: LearnerConfig = dataclasses.field(default_factory=LearnerConfig)
    replay: ReplayConfig = dataclasses.field(default_factory=ReplayConfig)
    selection: SelectionConfig = dataclasses.field(default_factory=SelectionConfig)
    sensors: dict = dataclasses.field(default_factory=dict)  # sensor overrides (train/resolve.py)
    net: dict = dataclasses.field(default_factory=dict)  # NetConfig overrides for this stage

    def check(self, p: str) -> None:
        """Every section's own checks (validate.validate adds those across sections and stages)."""
        for name in SECTIONS:
            getattr(self, name).check(f"{p}.{name}")
        for m, src in self.transfer.load.items():
            if isinstance(src, list) and len(src) != self.selection.restarts:
                raise ConfigError(f"{p}.transfer.load.{m}: a list is one source per restart: {len(src)} sources "
                                  f"for selection.restarts = {self.selection.restarts}")

    def for_restart(self, restart: int) -> "StageConfig":
        """The stage as one of its restarts trains it (its own `load` sources)."""
        return dataclasses.replace(self, transfer=self.transfer.for_restart(restart))


@dataclasses.dataclass(frozen=True)
class RunConfig:
    name: str = "curriculum"
    seed: int = 0
    out_dir: str = "runs"
    net_preset: str = "cpu"
    net: dict = dataclasses.field(default_factory=dict)
    tensorboard: bool = True
    # Stages that do not load from one another train side by side, at most this many at once
    # (train.run.run; the curriculum's stages 2 and 3 both load only stage 1). 1: in order.
    concurrent_stages: int = 2
    stages: tuple[StageConfig, ...] = ()


STAGE_FIELDS = {f.name: f for f in dataclasses.fields(StageConfig)}
RUN_FIELDS = {f.name: f for f in dataclasses.fields(RunConfig)}
TOP_KEYS = set(RUN_FIELDS) | {"defaults", "base"}
# The command line's shorthand: a section key alone (`batch_size=64`) names its one section.
SECTION_OF = {f.name: name for name, cls in SECTIONS.items() for f in dataclasses.fields(cls)}
