"""Throughput benchmark: MJX env steps/s per batch size and sensing mode, against native MuJoCo,
and the training loop's own throughput.

    python -m terranav_jax.benchmark [--json out.json] [--markdown out.md] [--plot bench.png]
        [--sizes 1,16,64,256,1024] [--modes physics,depth,points,full] [--steps 20] [--rounds 3]
        [--devices auto] [--train] [--train-stages pose,full] [--train-envs 32] [--train-config FILE]
        [--train-iterations 20] [--train-chunks 2]

Env stepping: for every (N, mode) it reports compile time, env-steps/s (VecEnv.step with
auto-reset, in a jitted scan as the training chunk runs it), the peak host memory of that row (the kernel's RSS
high-water mark is reset before each row) and, where the backend reports it, the device's
peak bytes in use. The reference is the same vehicle on the same terrains stepped by native
MuJoCo C through `mujoco.rollout` with one thread per core, fed from `env.to_mujoco`, with
the wheel targets held constant (open loop: rollout has no controller callback). Every env
row, even `physics`, also casts the collision camera's band for d_obs (the termination and
reward input of every stage), which native does not; so beside native the `physics` mode
also times MJX's physics alone (`physics alone`: the control period's substeps with the
drive loop, nothing else; like native, timed over at least 1 s), the like-for-like ratio.

This machine's speed can drift by 1.5x within minutes, so every row is timed `--rounds` times
(default 3) and reports the median: an env row times that many consecutive chunks; physics
alone and native alternate, round by round, and the ratio is the median of the rounds' ratios.

Training (`--train`): the jitted `chunk` of `make_train` for the shipped pose stage
(configs/stage1_pose.yaml) and the full pose + image + point stage (configs/stage4_full.yaml,
cpu preset), with N envs and a chunk of `--train-iterations` iterations: compile time
(ahead of time, `lower().compile()`), iterations/s and env-steps/s over `--train-chunks`
timed chunks after a warm-up chunk; updates run in every timed chunk (learning_starts is
set to 2 iterations).

Devices: by default (`--devices auto`) every row uses every device (`jax.devices()`) when
N divides evenly over them, sharding the env batch over a 'data' mesh
(terranav_jax.train.sharding); other rows run on one device. `--devices 1` forces one.
The `devices` column says what each row used. Output: a markdown table on stdout (and
`--markdown`), optional JSON and a plot.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import time
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from terranav_jax.compilation_cache import enable_compilation_cache
from terranav_jax import xla_options

MODES = ("physics", "depth", "points", "full")
TRAIN_STAGES = {"pose": "stage1_pose.yaml", "full": "stage4_full.yaml"}


def sensor_config(mode: str, preset: str = "paper"):
    """The env's sensing for a mode (none, depth only, points only, or depth + points) as a
    training stage of that network preset senses it: the depth camera at the preset's image
    size and the preset's point count (`train.resolve`, as `train` builds its env), so the
    cpu preset's rows time the 50 x 50 camera and 64 points that the curriculum trains with."""
    if mode == "physics":
        return None
    from terranav_jax.nets.config import get_preset
    from terranav_jax.train.resolve import sensor_config as training_sensors

    net = get_preset(preset)
    modalities = {"depth": ("image",), "points": ("point",), "full": ("image", "point")}[mode]
    overrides = {"preset": preset}
    if "image" in modalities:
        overrides["depth"] = {"height": int(net.image_size[0]), "width": int(net.image_size[1])}
    if "point" in modalities:
        overrides["points"] = {"n_points": int(net.num_points)}
    return training_sensors(modalities, overrides)


def make_bench_env(mode: str, scenario: str = "rugged_obstacle", preset: str = "paper", wheel_contact: str = "mjx2"):
    from terranav_jax.env import EnvConfig, make_env

    return make_env(scenario, config=EnvConfig(sensors=sensor_config(mode, preset), auto_reset=False,
                                               wheel_contact=wheel_contact))


def reset_peak_rss() -> bool:
    """Resets the kernel's RSS high-water mark (Linux /proc/self/clear_refs), so the next
    `peak_rss_mib` is the peak since now. False where that is not possible."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def peak_rss_mib() -> float:
    """Peak resident host memory (MiB): since the last `reset_peak_rss`, else since start."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def device_peak_mib() -> float | None:
    """Largest `peak_bytes_in_use` over the local devices (MiB, since the process started;
    the backends offer no reset), or None where the backend keeps no such statistic (CPU)."""
    peaks = []
    for d in jax.local_devices():
        try:
            stats = d.memory_stats() or {}
        except Exception:  # noqa: BLE001 - backends without memory statistics
            stats = {}
        if "peak_bytes_in_use" in stats:
            peaks.append(stats["peak_bytes_in_use"] / 2**20)
    return max(peaks) if peaks else None


def _devices_for(n: int, devices="auto"):
    """The devices an N-env row shards over (None: one device). "auto" quietly falls back to
    one device when N does not divide over them; an explicit count must divide N."""
    from terranav_jax.train import sharding

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return sharding.resolve_devices(n, devices)


def time_mjx(env, n: int, steps: int, seed: int = 0, devices="auto", warm_chunks: int = 0, rounds: int = 1) -> dict:
    """Env-steps/s of `steps` VecEnv steps (auto-reset from the pool) in one jitted `lax.scan`
    with the state donated, as the training chunk runs them; compile_s is the first such chunk
    (compile + run), then `warm_chunks` more run untimed (episodes under way: solids come into
    the sensors' view), and the next `rounds` chunks are timed one by one (the first starts
    `steps_before` steps after reset): env_steps_per_s is their median, `rates` each one's."""
    from terranav_jax.env.vec import VecEnv, VecState
    from terranav_jax.train import sharding

    venv = VecEnv(env, n)
    devs = _devices_for(n, devices)
    reset_peak_rss()

    def run(vs, actions):
        return jax.lax.scan(lambda c, a: (venv.step(c, a), None), vs, actions)[0]

    if devs:
        mesh = sharding.make_mesh(devs)
        env_sh = sharding.env_sharding(mesh)
        act_sh = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec(None, sharding.DATA))
        vec_sh = VecState(env=env_sh, pool=sharding.replicated(mesh))
        reset = jax.jit(venv.reset, out_shardings=vec_sh)
        chunk = xla_options.jit(run, donate_argnums=0, in_shardings=(vec_sh, act_sh), out_shardings=vec_sh)
        put = lambda a: sharding.put(a, act_sh)  # noqa: E731
    else:
        reset, chunk, put = jax.jit(venv.reset), xla_options.jit(run, donate_argnums=0), jnp.asarray
    t0 = time.perf_counter()
    state = jax.block_until_ready(reset(jax.random.PRNGKey(seed)))
    reset_s = time.perf_counter() - t0  # compile + one reset
    actions = put(np.asarray(jax.random.randint(jax.random.PRNGKey(seed + 1), (steps, n), 0, env.num_actions)))
    t0 = time.perf_counter()
    state = jax.block_until_ready(chunk(state, actions))
    compile_s = time.perf_counter() - t0  # compile + one chunk
    for _ in range(warm_chunks):
        state = chunk(state, actions)
    state = jax.block_until_ready(state)
    walls = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        state = jax.block_until_ready(chunk(state, actions))
        walls.append(time.perf_counter() - t0)
    rates = [n * steps / w for w in walls]
    return {"devices": len(devs) if devs else 1, "compile_s": compile_s, "reset_compile_s": reset_s,
            "steps_before": steps * (1 + warm_chunks),
            "env_steps_per_s": float(np.median(rates)), "rates": rates, "wall_s": sum(walls),
            "peak_rss_mib": peak_rss_mib(), "device_peak_mib": device_peak_mib(), "state": state}


def physics_alone_timer(env, n: int, steps: int, seed: int = 0):
    """MJX's physics alone, the work that the native row times: each control period's substeps
    (the drive loop's wheel targets and `mjx.step`) on the same N worlds as `time_mjx`'s (its
    reset key), random lattice actions, no sensing (so no d_obs camera band), reward, termination
    or reset, on one device. The env rows add those to this. Returns (compile_s, timed): `timed(
    min_s)` runs the `steps` control steps from the same start until at least `min_s` seconds
    have been timed and returns (env-steps/s at the mean rate, seconds timed, runs)."""
    from terranav_jax.env.vec import VecEnv

    states = jax.block_until_ready(jax.jit(VecEnv(env, n).reset)(jax.random.PRNGKey(seed))).env
    hdata = jax.vmap(lambda w: (w.hf.z / w.hf.z_max).ravel())(states.info["world"])
    actions = jnp.asarray(np.asarray(jax.random.randint(jax.random.PRNGKey(seed + 1), (steps, n), 0, env.num_actions)))

    def period(carry, action):
        data, integral = carry
        return jax.vmap(env.physics)(data, hdata, jax.vmap(env.command)(action), integral), None

    run = xla_options.jit(lambda data, integral: jax.lax.scan(period, (data, integral), actions)[0])
    start = (states.data, states.info["drive_integral"])
    t0 = time.perf_counter()
    jax.block_until_ready(run(*start))
    compile_s = time.perf_counter() - t0  # compile + one run

    def timed(min_s: float = 1.0):
        repeats, wall = 0, 0.0
        while wall < min_s:
            t0 = time.perf_counter()
            data, _ = jax.block_until_ready(run(*start))
            wall += time.perf_counter() - t0
            repeats += 1
        assert bool(jnp.all(jnp.isfinite(data.qpos)))
        return repeats * n * steps / wall, wall, repeats

    return compile_s, timed


def native_timer(env, n: int, steps: int, seed: int = 0, threads: int | None = None):
    """Native MuJoCo C on the same worlds, all cores, open-loop constant wheel targets, with the
    same model (solver settings included). Returns (threads, timed): `timed(min_s)` repeats the
    rollout of `steps` control steps until at least `min_s` seconds have been timed (a short
    timing is dominated by thread start-up) and returns (env-steps/s, seconds timed, runs)."""
    import mujoco
    from mujoco import rollout

    threads = threads or os.cpu_count() or 1
    # one jitted reset, on the host: an eager vmap would dispatch (and compile) every op of the
    # reset on its own, ~700 small programs, 50 s even at n = 4
    states = jax.device_get(jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(seed), n)))
    models, datas0 = [], []
    for i in range(n):
        m, d = env.to_mujoco(jax.tree.map(lambda a: a[i], states))
        models.append(m)
        datas0.append(d)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    size = mujoco.mj_stateSize(models[0], spec)
    init = np.zeros((n, size))
    for i, (m, d) in enumerate(zip(models, datas0)):
        mujoco.mj_getState(m, d, init[i], spec)
    nstep = steps * env.config.substeps
    wheel = 0.8 / 0.15  # 0.8 m/s straight ahead
    control = np.full((n, nstep, models[0].nu), wheel)
    datas = [mujoco.MjData(models[0]) for _ in range(threads)]
    rollout.rollout(models, datas, init[:, :], control[:, :2])  # warm the thread pool

    def timed(min_s: float = 1.0):
        repeats, wall = 0, 0.0
        while wall < min_s:
            t0 = time.perf_counter()
            state, _ = rollout.rollout(models, datas, init, control)
            wall += time.perf_counter() - t0
            repeats += 1
        assert np.isfinite(state).all()
        return repeats * n * steps / wall, wall, repeats

    return threads, timed


def time_physics_and_native(env, n: int, steps: int, rounds: int = 3, seed: int = 0, min_s: float = 1.0,
                            threads: int | None = None) -> tuple[dict, dict]:
    """(physics alone row, native row), timed in `rounds` alternating pairs (MJX then native,
    each for at least `min_s` s), so that both see the same spells of a machine whose speed
    drifts: each row's env_steps_per_s is the median of its rounds, `ratio` the median of the
    rounds' MJX / native ratios (`ratios`)."""
    compile_s, alone = physics_alone_timer(env, n, steps, seed)
    threads, native = native_timer(env, n, steps, seed, threads)
    mjx_rates, native_rates, mjx_wall, native_wall = [], [], 0.0, 0.0
    for _ in range(rounds):
        rate, wall, _ = alone(min_s)
        mjx_rates.append(rate)
        mjx_wall += wall
        rate, wall, _ = native(min_s)
        native_rates.append(rate)
        native_wall += wall
    ratios = [a / b for a, b in zip(mjx_rates, native_rates)]
    alone_row = {"mode": "physics alone", "n": n, "devices": 1, "compile_s": compile_s,
                 "env_steps_per_s": float(np.median(mjx_rates)), "rates": mjx_rates, "wall_s": mjx_wall,
                 "ratio": float(np.median(ratios)), "ratios": ratios}
    native_row = {"n": n, "env_steps_per_s": float(np.median(native_rates)), "rates": native_rates,
                  "physics_steps_per_s": float(np.median(native_rates)) * env.config.substeps,
                  "threads": threads, "wall_s": native_wall}
    return alone_row, native_row


def train_stage_config(kind: str, num_envs: int, iterations: int, chunks: int = 2, buffer_size: int | None = None):
    """(RunConfig, StageConfig) of a shipped stage resized for timing: N envs, chunks of
    `iterations` (a warm-up one plus `chunks`), learning from the second iteration (the
    trainer needs 2 rows), and (optionally) a smaller buffer."""
    from terranav_jax.train.config import CONFIG_DIR, load_config

    if kind not in TRAIN_STAGES:
        raise ValueError(f"training stage {kind!r}: choose from {sorted(TRAIN_STAGES)}")
    over = [f"stages.0.num_envs={num_envs}", f"stages.0.chunk_iterations={iterations}",
            f"stages.0.iterations={iterations * (chunks + 1)}", f"stages.0.learning_starts={num_envs}",
            # no evaluations, model selection or restarts: they run between chunks, not in them
            "stages.0.eval_episodes=0", "stages.0.eval_every=0", "stages.0.select_best=false",
            "stages.0.screen_episodes=0", "stages.0.restarts=1"]
    if buffer_size is not None:
        over.append(f"stages.0.buffer_size={buffer_size}")
    cfg = load_config(CONFIG_DIR / TRAIN_STAGES[kind], over, check_sources=False)
    return cfg, cfg.stages[0]


def file_stage_config(path, num_envs: int | None = None):
    """(RunConfig, StageConfig) of the first stage of a run config file as written, or with
    `num_envs` envs (--train-envs)."""
    from terranav_jax.train.config import load_config

    cfg = load_config(path, [] if num_envs is None else [f"stages.0.num_envs={num_envs}"], check_sources=False)
    return cfg, cfg.stages[0]


def time_training(kind: str = "pose", num_envs: int | None = 32, iterations: int = 20, chunks: int = 2,
                  devices="auto", buffer_size: int | None = None, seed: int = 0, config=None) -> dict:
    """Iterations/s and env-steps/s of the jitted training chunk (env step + replay + updates).

    `config`: a run config file whose first stage is timed as written (its chunk_iterations
    replaces `iterations`; `num_envs`, when given, replaces its num_envs); `kind` then only
    labels the row."""
    import chex

    from terranav_jax.train.resolve import net_config
    from terranav_jax.train.learners import make_trainer

    if config is not None:
        cfg, stage = file_stage_config(config, num_envs)
        num_envs, iterations = stage.collection.num_envs, stage.collection.chunk_iterations
    else:
        cfg, stage = train_stage_config(kind, num_envs or 32, iterations, chunks, buffer_size)
    devs = _devices_for(num_envs, devices)
    reset_peak_rss()
    chex.clear_trace_counter()  # the chunk asserts one trace per trainer; a process may time several
    t0 = time.perf_counter()
    trainer = make_trainer(stage, net_config(cfg, stage), devices=devs if devs else None, keep=False)  # timed afresh
    state = jax.block_until_ready(trainer.init_state(jax.random.PRNGKey(seed)))
    init_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    chunk = trainer.chunk.lower(state).compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    state, _ = jax.block_until_ready(chunk(state))  # warm-up: fills the buffer, starts learning
    warmup_s = time.perf_counter() - t0
    g0 = int(state.grad_steps)
    t0 = time.perf_counter()
    for _ in range(chunks):
        state, metrics = chunk(state)
    jax.block_until_ready((state, metrics))
    wall = time.perf_counter() - t0
    its = chunks * iterations
    return {"stage": kind, "scenario": stage.task.scenario, "modalities": list(stage.task.modalities), "n": num_envs,
            "devices": len(devs) if devs else 1, "iterations": its, "batch_size": stage.learner.batch_size,
            "grad_steps": int(state.grad_steps) - g0, "buffer_size": stage.replay.buffer_size,
            "init_s": init_s, "compile_s": compile_s, "warmup_chunk_s": warmup_s, "wall_s": wall,
            "iterations_per_s": its / wall, "env_steps_per_s": its * num_envs / wall,
            "peak_rss_mib": peak_rss_mib(), "device_peak_mib": device_peak_mib()}


def _f(v, fmt=".0f"):
    return "-" if v is None or (isinstance(v, float) and not np.isfinite(v)) else format(v, fmt)


def markdown(out: dict) -> str:
    """The benchmark's result (main's JSON dict) as markdown tables."""
    native = {r["n"]: r for r in out.get("native", [])}
    lines = [f"# terranav_jax benchmark: {out['host']} {out['platform']} {out['device']}, "
             f"{out['device_count']} device(s), {out['cpu_count']} cores, jax {out['jax']}, "
             f"{out['steps']} steps per point", ""]
    if out.get("results") or native:
        lines += ["| mode | N | devices | env-steps/s | compile (s) | peak host RSS (MiB) | peak device (MiB) "
                  "| x native MuJoCo |", "|---|---|---|---|---|---|---|---|"]
        for r in out.get("results", []):
            ratio = r["env_steps_per_s"] / native[r["n"]]["env_steps_per_s"] if r["n"] in native else None
            lines.append(f"| {r['mode']} | {r['n']} | {r['devices']} | {_f(r['env_steps_per_s'])} "
                         f"| {_f(r['compile_s'], '.1f')} | {_f(r['peak_rss_mib'])} | {_f(r['device_peak_mib'])} "
                         f"| {_f(ratio, '.2f')} |")
        for r in out.get("physics_alone", []):
            ratio = r.get("ratio")  # the median of alternating rounds' ratios
            lines.append(f"| physics alone (MJX step, no d_obs) | {r['n']} | {r['devices']} | {_f(r['env_steps_per_s'])} "
                         f"| {_f(r['compile_s'], '.1f')} | - | - | {_f(ratio, '.2f')} |")
        for n, r in sorted(native.items()):
            lines.append(f"| native MuJoCo ({r['threads']} threads) | {n} | - | {_f(r['env_steps_per_s'])} "
                         f"| - | - | - | 1.00 |")
    if out.get("training"):
        lines += ["", "Training loop (jitted chunk: env step + replay + gradient updates)", "",
                  "| stage | modalities | N | devices | batch | iterations/s | env-steps/s | grad steps "
                  "| compile (s) | peak host RSS (MiB) | peak device (MiB) |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in out["training"]:
            lines.append(f"| {r['stage']} ({r['scenario']}) | {'+'.join(r['modalities'])} | {r['n']} "
                         f"| {r['devices']} | {r['batch_size']} | {_f(r['iterations_per_s'], '.2f')} "
                         f"| {_f(r['env_steps_per_s'])} | {r['grad_steps']} | {_f(r['compile_s'], '.1f')} "
                         f"| {_f(r['peak_rss_mib'])} | {_f(r['device_peak_mib'])} |")
    return "\n".join(lines) + "\n"


def plot(results: list[dict], native: dict, path: str, alone: list[dict] | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for mode in MODES:
        rows = sorted((r for r in results if r["mode"] == mode), key=lambda r: r["n"])
        if rows:
            ax.plot([r["n"] for r in rows], [r["env_steps_per_s"] for r in rows], "o-", label=f"MJX env ({mode})")
    rows = sorted(alone or [], key=lambda r: r["n"])
    if rows:
        ax.plot([r["n"] for r in rows], [r["env_steps_per_s"] for r in rows], "k:^", label="MJX physics alone")
    rows = sorted(native.values(), key=lambda r: r["n"])
    if rows:
        ax.plot([r["n"] for r in rows], [r["env_steps_per_s"] for r in rows], "k--s", label="native MuJoCo (rollout)")
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xlabel("number of envs N")
    ax.set_ylabel("env steps / s (0.1 s control step)")
    ax.set_title(f"terranav_jax throughput on {jax.devices()[0].device_kind}")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def parse_devices(text: str):
    if text == "auto":
        return "auto"
    n = int(text)
    if n < 1:
        raise ValueError(text)
    return None if n == 1 else n


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="1,16,64,256,1024", help="env batch sizes N ('' for none)")
    ap.add_argument("--modes", default=",".join(MODES))
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--preset", default="paper", help="network preset whose sensors the env renders (paper: 100x100 depth, 1024 points; cpu: 50x50, 64)")
    ap.add_argument("--warm-chunks", type=int, default=0,
                    help="env rows: chunks of --steps run untimed after the compile, so the timed steps are "
                         "mid-episode (solids in the sensors' view) rather than just after reset")
    ap.add_argument("--rounds", type=int, default=3,
                    help="timings per row: env rows time this many chunks, physics alone and native "
                         "alternate this many times; each row reports the median")
    ap.add_argument("--devices", default="auto", help="'auto' (every device where N divides) or a count")
    ap.add_argument("--json", default=None)
    ap.add_argument("--markdown", default=None, help="also write the markdown tables here")
    ap.add_argument("--plot", default=None)
    ap.add_argument("--no-native", action="store_true")
    ap.add_argument("--wheel-contact", choices=("mjx", "mjx2", "closest"), default="mjx2",
                    help="MJX wheel-terrain collider of the env rows (EnvConfig.wheel_contact)")
    ap.add_argument("--train", action="store_true", help="also time the training loop")
    ap.add_argument("--train-stages", default="pose,full", help=f"from {sorted(TRAIN_STAGES)}")
    ap.add_argument("--train-envs", default=None,
                    help="comma-separated N for the training timing (default: 32, or --train-config's own)")
    ap.add_argument("--train-iterations", type=int, default=20, help="iterations per chunk")
    ap.add_argument("--train-chunks", type=int, default=2, help="timed chunks (after one warm-up chunk)")
    ap.add_argument("--train-buffer", type=int, default=None, help="replay buffer size (default: the config's)")
    ap.add_argument("--train-config", default=None,
                    help="time the first stage of this run config as written (its num_envs, chunk_iterations, "
                         "buffer and learner) instead of the shipped stages; --train-chunks still applies")
    args = ap.parse_args(argv)
    try:
        sizes = [int(s) for s in args.sizes.split(",") if s]
        train_envs = [int(s) for s in (args.train_envs or "32").split(",") if s]
    except ValueError:
        ap.error(f"--sizes/--train-envs: expected comma-separated integers, got {args.sizes!r}, {args.train_envs!r}")
    try:
        devices = parse_devices(args.devices)
    except ValueError:
        ap.error(f"--devices: 'auto' or a positive integer, got {args.devices!r}")
    if isinstance(devices, int) and devices > len(jax.devices()):
        ap.error(f"--devices {devices}: only {len(jax.devices())} device(s) present")
    modes = [m for m in args.modes.split(",") if m]
    stages = [s for s in args.train_stages.split(",") if s]
    bad = [m for m in modes if m not in MODES] + [s for s in stages if s not in TRAIN_STAGES]
    if bad or any(s < 1 for s in sizes + train_envs) or args.steps < 1 or args.train_iterations < 1 \
            or args.train_chunks < 1:
        ap.error(f"--modes must be from {MODES}, --train-stages from {sorted(TRAIN_STAGES)}, sizes, "
                 f"steps, iterations and chunks positive (got {bad or args.sizes})")
    if args.warm_chunks < 0:
        ap.error(f"--warm-chunks must be >= 0, got {args.warm_chunks}")
    if args.rounds < 1:
        ap.error(f"--rounds must be >= 1, got {args.rounds}")
    train_file = None
    if args.train_config is not None:
        from terranav_jax.train.config import ConfigError

        try:
            _, train_file = file_stage_config(args.train_config)
        except (ConfigError, OSError) as e:
            ap.error(f"--train-config: {e}")
        stages = [train_file.name]
        if args.train_envs is None:
            train_envs = [train_file.collection.num_envs]
    if isinstance(devices, int):
        odd = [n for n in sizes + (train_envs if args.train else []) if n % devices]
        if odd:
            ap.error(f"--devices {devices}: N={odd} not divisible by {devices} (use --devices auto)")
    enable_compilation_cache()
    device = jax.devices()[0]
    out = {"host": platform.node(), "device": device.device_kind, "platform": device.platform,
           "device_count": len(jax.devices()), "cpu_count": os.cpu_count(), "jax": jax.__version__,
           "steps": args.steps, "rounds": args.rounds, "wheel_contact": args.wheel_contact, "results": [], "physics_alone": [], "native": [], "training": []}
    print(markdown(out).splitlines()[0], flush=True)
    native = {}
    for mode in modes:
        env = make_bench_env(mode, preset=args.preset, wheel_contact=args.wheel_contact)
        for n in sizes:
            r = time_mjx(env, n, args.steps, devices=devices, warm_chunks=args.warm_chunks, rounds=args.rounds)
            r.pop("state")
            out["results"].append({"mode": mode, "n": n, **r})
            print(f"  {mode:8s} N={n:5d} on {r['devices']} device(s)  {r['env_steps_per_s']:9.0f} env-steps/s  "
                  f"compile {r['compile_s']:6.1f}s  peak RSS {r['peak_rss_mib']:.0f} MiB", flush=True)
            if mode == "physics" and not args.no_native:  # like for like: physics against physics
                alone, native[n] = time_physics_and_native(env, n, args.steps, args.rounds)
                out["physics_alone"].append(alone)
                print(f"  physics alone N={n:5d} on 1 device(s)  {alone['env_steps_per_s']:9.0f} env-steps/s  "
                      f"compile {alone['compile_s']:6.1f}s  native {native[n]['env_steps_per_s']:.0f}  "
                      f"x native {alone['ratio']:.2f} (rounds {', '.join(f'{x:.2f}' for x in alone['ratios'])})",
                      flush=True)
    out["native"] = list(native.values())
    if args.train:
        for kind in stages:
            for n in train_envs:
                r = time_training(kind, n, args.train_iterations, args.train_chunks, devices, args.train_buffer,
                                  config=args.train_config)
                out["training"].append(r)
                print(f"  train {kind:5s} N={n:5d} on {r['devices']} device(s)  {r['iterations_per_s']:8.2f} it/s  "
                      f"{r['env_steps_per_s']:9.0f} env-steps/s  compile {r['compile_s']:6.1f}s", flush=True)
    md = markdown(out)
    print()
    print(md, end="")
    if args.markdown:
        Path(args.markdown).write_text(md)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
    if args.plot:
        plot(out["results"], native, args.plot, out["physics_alone"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
