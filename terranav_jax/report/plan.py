"""The reproduction plan (`configs/reproduce.yaml`): which runs fill which table rows, checked.

A plan names its rows; a row is a training config (with key=value overrides) or a policy that
needs no training (`policy: straight`, acting every `control_dt` seconds when the row sets
one), and the table rows it fills (`results`: a table, an
algorithm key of `tables.TABLE_IV` / `TABLE_V_ROWS` / `TABLE_VI` / `TABLE_VII`, the stage
evaluated, the scenes, the protocol and episodes of its evaluation, and the run or stage it is
compared with). Evaluations default to the plan's `episodes_per_scene` fixed-seed episodes a
scene; a Table V result defaults to the paper's scene, protocol and episodes for its row (100
random starts on flat_open, 100 fixed-seed episodes on flat_obstacle, 10 centreline starts on
rugged_open); results.json and RESULTS.md name the scene, protocol and episodes of every row. Each row trains once per seed, in plan order, into
`<out>/<row>-s<seed>/`. In overrides `{row}` is the run folder of an earlier row at the same
seed (e.g. `load.pose={curriculum}/stage1_pose`).

Archive (`archive`, default docs/report/runs): a finished row's run is copied there in small
form (config, logs, done.json, the parameters of the stages other rows load) with its
evaluations, so that a fresh checkout has every finished row: `run_dir` and `evaluation_path`
read the working copy under `out` when it exists and the archived one otherwise
(`report/archive.py`).

Budgets: a stage's env steps are num_envs x iterations x restarts (every restart is paid for);
a run's are the sum over its stages. A learned result whose budget is below its reference's
(`reference: curriculum/stage4_full` or `reference: curriculum`, the whole run) is refused
before anything trains. Every error is one line naming the plan file and the key.
"""

from __future__ import annotations

import dataclasses
import functools
import re
from pathlib import Path

from terranav_jax.report import tables as T

# Each table's rows: key -> (title, the paper's numbers or None for a row of ours)
TABLES = {"IV": T.TABLE_IV, "V": {k: (T.table_v_title(v), v) for k, v in T.TABLE_V_ROWS.items()}, "VI": T.TABLE_VI,
          "VII": {**T.TABLE_VII, "straight": ("Straight to the goal (no network; not in the paper)", None)}}
POLICIES = ("straight", "random")
PLACEHOLDER = re.compile(r"\{([A-Za-z0-9_]+)\}")


class PlanError(ValueError):
    """A plan that cannot run; the message is one line naming the file and the key."""


@dataclasses.dataclass(frozen=True)
class Result:
    table: str
    algorithm: str
    stage: str | None  # the stage evaluated (None: the run's last stage)
    scenes: tuple[str, ...]
    reference: str | None  # "<row>" (a whole run) or "<row>/<stage>"
    protocol: str = "fixed_seed"  # terranav_jax.evaluate's --protocol
    episodes: int | None = None  # episodes a scene (None: the plan's episodes_per_scene)
    note: str = ""  # how this row was trained differently from the rows it is compared with (in its table)


@dataclasses.dataclass(frozen=True)
class Row:
    name: str
    config: str | None
    policy: str | None
    overrides: tuple[str, ...]
    results: tuple[Result, ...]
    control_dt: float | None = None  # a policy row's control period (None: EnvConfig's default)

    @property
    def learned(self) -> bool:
        return self.config is not None

    def depends_on(self) -> list[str]:
        return sorted({m for o in self.overrides for m in PLACEHOLDER.findall(o)})


@dataclasses.dataclass(frozen=True)
class Plan:
    path: Path
    out: Path
    report: Path
    archive: Path  # where finished rows are kept in the repository (report/archive.py)
    seeds: tuple[int, ...]  # the seeds this call works on (--seeds)
    episodes_per_scene: int
    eval_seed: int
    rows: tuple[Row, ...]
    planned_seeds: tuple[int, ...] = ()  # the plan file's seeds: what results.json is complete against
    every_row: tuple[Row, ...] = ()  # the plan file's rows (`rows` may be narrowed by --rows)

    def episodes(self, result: Result) -> int:
        """Episodes a scene of the result's evaluations."""
        return result.episodes or self.episodes_per_scene

    def row(self, name: str) -> Row:
        return next(r for r in self.every_row or self.rows if r.name == name)

    def live_dir(self, row: str, seed: int) -> Path:
        """The row's training folder (large: replay, optimiser state), under `out`."""
        return self.out / f"{row}-s{seed}"

    def archived_dir(self, row: str, seed: int) -> Path:
        """The row's archived run (small, in the repository), under `archive`."""
        return self.archive / f"{row}-s{seed}"

    def run_dir(self, row: str, seed: int) -> Path:
        """The training folder when it exists, else the archived run when that exists, else the
        training folder to be made."""
        live, kept = self.live_dir(row, seed), self.archived_dir(row, seed)
        return kept if not (live / "config.yaml").exists() and (kept / "config.yaml").exists() else live

    def overrides(self, row: Row, seed: int) -> list[str]:
        """The row's overrides with `{row}` placeholders filled in, then its seed and name."""
        fill = lambda o: PLACEHOLDER.sub(lambda m: str(self.run_dir(m.group(1), seed)), o)  # noqa: E731
        return [fill(o) for o in row.overrides] + [f"seed={seed}", f"name={row.name}-s{seed}",
                                                    f"out_dir={self.out}"]


def _fail(path, key: str, message: str):
    raise PlanError(f"{path}: {key}: {message}")


def load_plan(path="configs/reproduce.yaml", seeds=None, rows=None, episodes=None) -> Plan:
    """The plan in `path` (YAML, safe loading), checked; `seeds`, `rows` (names, with the rows
    they depend on) and `episodes` narrow it (the CLI's --seeds, --rows, --episodes: the
    episodes of every evaluation, Table V's included)."""
    from terranav_jax.train.files import RunFileError, read_yaml

    path = Path(path)
    if not path.exists():
        raise PlanError(f"{path}: no such plan file")
    try:
        data = read_yaml(path)
    except RunFileError as e:
        raise PlanError(str(e)) from None
    if not isinstance(data, dict):
        raise PlanError(f"{path}: expected a mapping with out, report, seeds, episodes_per_scene, rows")
    known = {"out", "report", "archive", "seeds", "episodes_per_scene", "eval_seed", "scenes", "rows"}
    for k in data:
        if k not in known:
            _fail(path, k, f"unknown key (known: {', '.join(sorted(known))})")
    planned = tuple(data.get("seeds", [0]))
    seeds = planned if seeds is None else tuple(seeds)
    for key, value in (("seeds", planned), ("--seeds", seeds)):
        if not value or not all(isinstance(s, int) and s >= 0 for s in value):
            _fail(path, key, f"a list of non-negative integers, got {list(value)}")
    n = data.get("episodes_per_scene", 100) if episodes is None else episodes
    if not isinstance(n, int) or n < 1:
        _fail(path, "episodes_per_scene", f"a positive integer, got {n!r}")
    default_scenes = tuple(data.get("scenes", list(T.TEST_SCENES)))
    raw = data.get("rows")
    if not isinstance(raw, list) or not raw:
        _fail(path, "rows", "a non-empty list of rows")
    parsed: list[Row] = []
    for i, r in enumerate(raw):
        parsed.append(_row(path, f"rows[{i}]", r, default_scenes, [p.name for p in parsed]))
    if episodes is not None:
        parsed = [dataclasses.replace(r, results=tuple(dataclasses.replace(x, episodes=None) for x in r.results))
                  for r in parsed]
    plan = Plan(path=path, out=Path(data.get("out", "runs/reproduce")), report=Path(data.get("report", "docs/report")),
                archive=Path(data.get("archive", "docs/report/runs")),
                seeds=seeds, episodes_per_scene=n, eval_seed=int(data.get("eval_seed", 0)), rows=tuple(parsed),
                planned_seeds=tuple(dict.fromkeys(planned + seeds)), every_row=tuple(parsed))
    if rows is not None:
        plan = _narrow(plan, rows)
    check_budgets(plan)
    return plan


def _row(path, where: str, r, default_scenes, earlier: list[str]) -> Row:
    if not isinstance(r, dict):
        _fail(path, where, f"expected a mapping, got {r!r}")
    known = {"name", "config", "policy", "control_dt", "overrides", "results"}
    for k in r:
        if k not in known:
            _fail(path, f"{where}.{k}", f"unknown key (known: {', '.join(sorted(known))})")
    name = r.get("name")
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_]+", name):
        _fail(path, f"{where}.name", f"letters, digits and _ only, got {name!r}")
    if name in earlier:
        _fail(path, f"{where}.name", f"{name!r} is already a row")
    config, policy = r.get("config"), r.get("policy")
    if (config is None) == (policy is None):
        _fail(path, where, "give exactly one of config (a training config) or policy (no training)")
    if config is not None and not Path(config).exists():
        _fail(path, f"{where}.config", f"no such file {config!r}")
    if policy is not None and policy not in POLICIES:
        _fail(path, f"{where}.policy", f"one of {list(POLICIES)}, got {policy!r}")
    control_dt = r.get("control_dt")
    if control_dt is not None:
        if config is not None:
            _fail(path, f"{where}.control_dt", "only for a policy row (a trained row acts at its config's task.control_dt)")
        if isinstance(control_dt, bool) or not isinstance(control_dt, (int, float)) or not (
                0.02 - 1e-9 <= control_dt <= 1.0 and abs(control_dt / 0.02 - round(control_dt / 0.02)) < 1e-6):
            _fail(path, f"{where}.control_dt", f"seconds in [0.02, 1], a multiple of the physics timestep 0.02, "
                  f"got {control_dt!r}")
        control_dt = float(control_dt)
    overrides = r.get("overrides", [])
    if not isinstance(overrides, list) or not all(isinstance(o, str) and "=" in o for o in overrides):
        _fail(path, f"{where}.overrides", "a list of key=value strings")
    for o in overrides:
        for dep in PLACEHOLDER.findall(o):
            if dep not in earlier:
                _fail(path, f"{where}.overrides", f"{{{dep}}} must name an earlier row (have: {earlier})")
    results = r.get("results")
    if not isinstance(results, list) or not results:
        _fail(path, f"{where}.results", "a non-empty list of {table, algorithm, ...}")
    out = []
    for j, x in enumerate(results):
        w = f"{where}.results[{j}]"
        if not isinstance(x, dict):
            _fail(path, w, f"expected a mapping, got {x!r}")
        for k in x:
            if k not in {"table", "algorithm", "stage", "scenes", "protocol", "episodes", "reference", "note"}:
                _fail(path, f"{w}.{k}", "unknown key (known: algorithm, episodes, note, protocol, reference, scenes, "
                      "stage, table)")
        table = x.get("table")
        if table not in TABLES:
            _fail(path, f"{w}.table", f"one of {list(TABLES)}, got {table!r}")
        if x.get("algorithm") not in TABLES[table]:
            _fail(path, f"{w}.algorithm", f"one of Table {table}'s rows {list(TABLES[table])}, got {x.get('algorithm')!r}")
        ref = x.get("reference")
        if ref is not None and (not isinstance(ref, str) or ref.split("/")[0] not in earlier + [name]):
            _fail(path, f"{w}.reference", f"'<row>' or '<row>/<stage>' of this or an earlier row, got {ref!r}")
        paper = T.TABLE_V_ROWS[x["algorithm"]] if table == "V" else None  # Table V: the paper's setup
        scenes = tuple(x.get("scenes", [paper.scenario] if paper else default_scenes))
        protocol = x.get("protocol", paper.protocol if paper else "fixed_seed")
        episodes = x.get("episodes", T.TABLE_V_EPISODES[paper.protocol] if paper else None)
        from terranav_jax.evaluate import PROTOCOLS

        if protocol not in PROTOCOLS:
            _fail(path, f"{w}.protocol", f"one of {list(PROTOCOLS)}, got {protocol!r}")
        if episodes is not None and (not isinstance(episodes, int) or isinstance(episodes, bool) or episodes < 1):
            _fail(path, f"{w}.episodes", f"a positive integer, got {episodes!r}")
        from terranav_jax.env import ScenarioError, load_scenario

        for s in scenes:
            try:
                load_scenario(s)
            except ScenarioError as e:
                _fail(path, f"{w}.scenes", str(e))
        note = x.get("note", "")
        if not isinstance(note, str):
            _fail(path, f"{w}.note", f"a string, got {note!r}")
        out.append(Result(table=table, algorithm=x["algorithm"], stage=x.get("stage"), scenes=scenes, reference=ref,
                          protocol=protocol, episodes=episodes, note=note.strip()))
    return Row(name=name, config=config, policy=policy, overrides=tuple(overrides), results=tuple(out),
               control_dt=control_dt)


def _narrow(plan: Plan, names) -> Plan:
    wanted = set()

    def add(n):
        if n not in {r.name for r in plan.rows}:
            raise PlanError(f"--rows: {n!r} is not a row of {plan.path} (rows: {[r.name for r in plan.rows]})")
        wanted.add(n)
        for dep in plan.row(n).depends_on():
            add(dep)

    for n in names:
        add(n)
    return dataclasses.replace(plan, rows=tuple(r for r in plan.rows if r.name in wanted))


# ---------------------------------------------------------------- configs and budgets
def row_config(plan: Plan, row: Row, seed: int):
    """The row's RunConfig at `seed` (its overrides filled in), checked like the train CLI's."""
    from terranav_jax.train.config import ConfigError

    path = Path(row.config)
    try:
        text = path.read_text() if path.is_file() else None
        return _load_row_config(row.config, str(path.resolve()), text, tuple(plan.overrides(row, seed)))
    except ConfigError as e:
        raise PlanError(f"{plan.path}: rows.{row.name}: {e}") from None


@functools.lru_cache(maxsize=256)
def _load_row_config(path: str, resolved: str, text: str | None, overrides: tuple[str, ...]):
    """load_config, once per config file text and overrides: one `reproduce` call asks for each
    row's config hundreds of times (budgets, run states, results), and each load validates.
    (Keyed by the file's text: an edited row file is read again; an edited base file is not.)"""
    from terranav_jax.train.config import load_config

    return load_config(path, list(overrides), check_sources=False)


def stage_env_steps(stage) -> int:
    return stage.collection.num_envs * stage.collection.iterations * max(1, stage.selection.restarts)


def budget(cfg, stage: str | None = None) -> int:
    """Env steps of one stage of a run config, or of the whole run (stage None)."""
    stages = cfg.stages if stage is None else [s for s in cfg.stages if s.name == stage]
    if not stages:
        raise PlanError(f"{cfg.name}: no stage {stage!r} (stages: {[s.name for s in cfg.stages]})")
    return sum(stage_env_steps(s) for s in stages)


def evaluated_stage(cfg, result: Result) -> str:
    return result.stage if result.stage is not None else cfg.stages[-1].name


def result_control_dt(plan: Plan, row: Row, result: Result) -> float:
    """Seconds between the actions of the evaluated policy: its stage's task.control_dt, or a
    policy row's own (EnvConfig's default when it sets none)."""
    if row.learned:
        cfg = row_config(plan, row, plan.seeds[0])
        stage = evaluated_stage(cfg, result)
        return float(next(s for s in cfg.stages if s.name == stage).task.control_dt)
    if row.control_dt is not None:
        return row.control_dt
    from terranav_jax.env import EnvConfig

    return float(EnvConfig.__dataclass_fields__["control_dt"].default)


def result_budgets(plan: Plan, row: Row, result: Result, seed: int) -> tuple[int, int | None]:
    """(env steps behind the result, env steps of its reference), from the configs."""
    if not row.learned:
        return 0, None
    cfg = row_config(plan, row, seed)
    own = budget(cfg) if result.reference is not None and "/" not in result.reference else \
        budget(cfg, evaluated_stage(cfg, result))
    if result.reference is None:
        return own, None
    ref_row, _, ref_stage = result.reference.partition("/")
    ref_cfg = cfg if ref_row == row.name else row_config(plan, plan.row(ref_row), seed)
    return own, budget(ref_cfg, ref_stage or None)


def run_state(plan: Plan, row: Row, seed: int) -> str:
    """'done', 'partial' or 'todo' (a policy row: 'done', it has nothing to train)."""
    if not row.learned:
        return "done"
    run_dir = plan.run_dir(row.name, seed)
    if not (run_dir / "config.yaml").exists():
        return "todo"
    cfg = row_config(plan, row, seed)
    return "done" if all((run_dir / s.name / "done.json").exists() for s in cfg.stages) else "partial"


def evaluation_name(plan: Plan, row: Row, result: Result, stage: str, seed: int, scene: str) -> str:
    """`<row>-s<seed>-<stage>-<scene>-n<episodes>-e<eval_seed>[-<protocol>].json` (a policy row:
    `<row>[-dt<control_dt>]-<scene>-...`, the period named when the row sets one); the protocol
    is named when it is not fixed_seed."""
    who = f"{row.name}-s{seed}-{stage}" if row.learned else row.name + (
        f"-dt{row.control_dt:g}" if row.control_dt is not None else "")
    protocol = "" if result.protocol == "fixed_seed" else f"-{result.protocol}"
    return f"{who}-{scene}-n{plan.episodes(result)}-e{plan.eval_seed}{protocol}.json"


def evaluation_path(plan: Plan, row: Row, result: Result, stage: str, seed: int, scene: str) -> Path:
    """The evaluation's JSON under `out`, or the archived one when only that exists."""
    name = evaluation_name(plan, row, result, stage, seed, scene)
    live, kept = plan.out / "evaluations" / name, plan.archive / "evaluations" / name
    return kept if not live.exists() and kept.exists() else live


def check_budgets(plan: Plan) -> None:
    for row in plan.rows:
        for k, result in enumerate(row.results):
            if row.learned:
                cfg = row_config(plan, row, plan.seeds[0])
                if result.stage is not None and result.stage not in [s.name for s in cfg.stages]:
                    _fail(plan.path, f"rows.{row.name}.results[{k}].stage",
                          f"no stage {result.stage!r} in {row.config} (stages: {[s.name for s in cfg.stages]})")
            own, ref = result_budgets(plan, row, result, plan.seeds[0])
            if ref is not None and own < ref:
                _fail(plan.path, f"rows.{row.name}.results[{k}]",
                      f"{own:,} env steps, below its reference {result.reference}'s {ref:,}")
