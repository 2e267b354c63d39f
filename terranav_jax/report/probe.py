"""Do a trained network's encoders see the pits? Linear probes on its features (issue 21).

A policy can fail on a scene because its encoders do not tell what matters there, or because
its head does not act on what they tell. This separates the two: it drives the checkpoint's
own greedy policy (with probability `eps` a random action, for states off its usual path)
on a scene, keeps every step's observation, labels each step from the world ("a pit's rim
lies within D m straight ahead": `pit_ahead`), and fits one logistic regression per module on
that module's features (`QNetwork.encode`; the newest frame of the stacked modules). Train and
test steps come from different envs (the first 3/4 train). The score is the test AUC (1: the
label is a linear function of the features; 0.5: no linear trace of it) and the balanced
accuracy. "pose" (distance and bearing to the goal, speed, yaw rate) is the control: it knows
nothing of the terrain but what the policy's path betrays. It also reports what the policy
does when a pit is ahead: the greedy action's speed and turn, and its Q-values.

    python -m terranav_jax.report.probe --checkpoint models/curriculum-cpu
        [--scenario heldout_pit_field] [--envs 64] [--steps 150] [--eps 0.2] [--seed 0]
        [--ahead 1,2,3] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

PITS = 2  # World.features row of the pits (rewards.PITS_ROW)


def pit_ahead(features, xy, yaw, reach: float, samples: int = 10):
    """True where a pit's rim lies within `reach` m straight ahead of (xy, yaw): any of
    `samples` points from 0.3 m to `reach` along the heading inside a pit (`rewards.pit_distance`
    is 0 there). features: one world's (rows, slots, 6); xy (..., 2), yaw (...)."""
    import jax
    import jax.numpy as jnp

    from terranav_jax.env.rewards import pit_distance

    s = jnp.linspace(min(0.3, reach), reach, samples)
    heading = jnp.stack([jnp.cos(yaw), jnp.sin(yaw)], -1)
    pts = jnp.asarray(xy)[..., None, :] + s[:, None] * heading[..., None, :]
    d = jax.vmap(lambda p: pit_distance(jnp.asarray(features), p))(pts.reshape(-1, 2)).reshape(pts.shape[:-1])
    return jnp.any(d <= 0.0, -1)


def auc(scores, labels) -> float:
    """Area under the ROC curve of `scores` for boolean `labels` (ties share their mean rank)."""
    scores, labels = np.asarray(scores, float), np.asarray(labels, bool)
    n_pos, n_neg = int(labels.sum()), int((~labels).sum())
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    order = np.argsort(scores, kind="mergesort")
    ranks = np.empty(len(scores))
    ranks[order] = np.arange(1, len(scores) + 1)
    for v in np.unique(scores[order][np.r_[False, np.diff(scores[order]) == 0]]):  # ties
        ranks[scores == v] = ranks[scores == v].mean()
    return float((ranks[labels].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def fit_probe(X, y, train, steps: int = 800, lr: float = 0.05, l2: float = 1e-3):
    """Logistic regression on the `train` rows (features standardised, classes balanced);
    (test AUC, test balanced accuracy) on the others."""
    import jax
    import jax.numpy as jnp
    import optax

    X, y, train = np.asarray(X, np.float32), np.asarray(y, bool), np.asarray(train, bool)
    mu, sd = X[train].mean(0), X[train].std(0) + 1e-6
    X = (X - mu) / sd
    Xt, yt = jnp.asarray(X[train]), jnp.asarray(y[train], jnp.float32)
    pos_weight = (1.0 - yt.mean()) / jnp.maximum(yt.mean(), 1e-3)

    def loss(w):
        z = Xt @ w["w"] + w["b"]
        per = optax.sigmoid_binary_cross_entropy(z, yt) * jnp.where(yt > 0, pos_weight, 1.0)
        return per.mean() + l2 * jnp.sum(w["w"] ** 2)

    opt = optax.adam(lr)

    @jax.jit
    def fit(w):
        def step(c, _):
            w, o = c
            u, o = opt.update(jax.grad(loss)(w), o)
            return (optax.apply_updates(w, u), o), None

        return jax.lax.scan(step, (w, opt.init(w)), None, length=steps)[0][0]

    w = jax.device_get(fit({"w": jnp.zeros(X.shape[1]), "b": jnp.zeros(())}))
    z = X[~train] @ w["w"] + w["b"]
    yy = y[~train]
    bal = 0.5 * (((z > 0) & yy).sum() / max(yy.sum(), 1) + ((z <= 0) & ~yy).sum() / max((~yy).sum(), 1))
    return auc(z, yy), float(bal)


def collect(policy, env, net, envs: int, steps: int, eps: float, seed: int):
    """Every step of `envs` episodes of at most `steps` (eps-greedy): per-step newest-frame
    inputs of each module, position, yaw, Q-values and greedy action, the live mask (T, B), and the
    worlds' features (B, rows, slots, 6)."""
    import jax
    import jax.numpy as jnp

    from terranav_jax.env.ugv_env import quat_to_rpy
    from terranav_jax.nets.qnet import OBS_KEY, STACKED

    actions = env.actions
    modules = tuple(net.cfg.modalities)

    def step(carry, key):
        state, alive = carry
        k_q, k_r, k_e = jax.random.split(key, 3)
        q = policy.apply(policy.params, state.obs, k_q, actions)
        greedy = jnp.argmax(q, -1)
        a = jnp.where(jax.random.uniform(k_e, greedy.shape) < eps,
                      jax.random.randint(k_r, greedy.shape, 0, actions.shape[0]), greedy)
        nxt = jax.vmap(env.transition)(state, a)
        row = {m: (state.obs[OBS_KEY[m]][:, -1] if m in STACKED else state.obs[OBS_KEY[m]]) for m in modules}
        yaw = jax.vmap(lambda qt: quat_to_rpy(qt)[2])(state.data.qpos[:, 3:7])
        row.update(xy=state.data.qpos[:, :2], yaw=yaw, q=q, greedy=greedy, alive=alive)
        return (nxt, alive & ~nxt.done), row

    @jax.jit
    def run(key):
        k_reset, k_steps = jax.random.split(key)
        state = jax.vmap(env.reset)(jax.random.split(k_reset, envs))
        _, rows = jax.lax.scan(step, (state, jnp.ones(envs, bool)), jax.random.split(k_steps, steps))
        return rows, state.info["world"].features

    return jax.device_get(run(jax.random.PRNGKey(seed)))


def probe(checkpoint, scenario: str = "heldout_pit_field", envs: int = 64, steps: int = 150, eps: float = 0.2,
          seed: int = 0, ahead=(1.0, 2.0, 3.0)) -> dict:
    """The probe table (module docstring) as a dict."""
    import jax

    from terranav_jax.evaluate import make_eval_env
    from terranav_jax.nets import QNetwork
    from terranav_jax.policies import checkpoint_policy, find_stage
    from terranav_jax.train.resolve import net_config

    policy = checkpoint_policy(checkpoint, None, "R")
    cfg, st, _ = find_stage(checkpoint, None)
    net = QNetwork(net_config(cfg, st))
    env = make_eval_env(scenario, policy, "fixed_seed")
    rows, features = collect(policy, env, net, envs, steps, eps, seed)
    alive = rows["alive"]
    encode = jax.jit(lambda p, m, x: net.apply({"params": p}, m, x, method=QNetwork.encode), static_argnums=1)
    feats = {m: np.asarray(encode(policy.params, m, rows[m][alive])) for m in net.cfg.modalities}
    if len(feats) > 2:
        feats["all"] = np.concatenate(list(feats.values()), -1)
    env_of = np.broadcast_to(np.arange(envs)[None], alive.shape)[alive]
    train = env_of < (3 * envs) // 4
    act = np.asarray(env.actions)
    out = {"checkpoint": str(checkpoint), "scenario": scenario, "envs": envs, "steps": steps, "eps": eps,
           "seed": seed, "live_steps": int(alive.sum()), "ahead": {}}
    for reach in ahead:
        label = jax.jit(jax.vmap(lambda f, xy, yaw: pit_ahead(f, xy, yaw, reach), in_axes=(0, 1, 1), out_axes=1))
        lab = np.asarray(label(features, rows["xy"], rows["yaw"]))[alive]
        entry = {"positives": float(lab.mean()), "modules": {}, "policy": {}}
        for name, X in feats.items():
            a, bal = fit_probe(X, lab, train)
            entry["modules"][name] = {"auc": a, "balanced_accuracy": bal}
        q, chosen = rows["q"][alive], rows["greedy"][alive]  # the greedy action, whatever eps drove
        for tag, m in (("pit ahead", lab), ("no pit ahead", ~lab)):
            if m.any():
                entry["policy"][tag] = {"steps": int(m.sum()), "speed": float(act[chosen[m], 0].mean()),
                                        "abs_turn": float(np.abs(act[chosen[m], 1]).mean()),
                                        "q_max": float(q[m].max(-1).mean()),
                                        "q_spread": float((q[m].max(-1) - q[m].min(-1)).mean())}
        out["ahead"][f"{reach:g}"] = entry
    return out


def format_table(res: dict) -> str:
    lines = [f"{res['scenario']}: {res['live_steps']} live steps of {res['envs']} envs x {res['steps']} "
             f"(eps {res['eps']}, seed {res['seed']}); test AUC / balanced accuracy of a linear probe"]
    for reach, e in res["ahead"].items():
        lines.append(f"a pit within {reach} m straight ahead (positives {e['positives']:.3f}):")
        for name, s in e["modules"].items():
            lines.append(f"  {name:8s} AUC {s['auc']:.3f}  balanced accuracy {s['balanced_accuracy']:.3f}")
        for tag, p in e["policy"].items():
            lines.append(f"  policy, {tag}: {p['steps']} steps, speed {p['speed']:.2f} m/s, |turn| "
                         f"{p['abs_turn']:.2f} rad/s, max Q {p['q_max']:.1f}, Q spread {p['q_spread']:.2f}")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m terranav_jax.report.probe",
                                description="Linear probes: do a checkpoint's encoders see the pits ahead?")
    p.add_argument("--checkpoint", required=True, help="run folder or stage folder")
    p.add_argument("--scenario", default="heldout_pit_field")
    p.add_argument("--envs", type=int, default=64)
    p.add_argument("--steps", type=int, default=150)
    p.add_argument("--eps", type=float, default=0.2, help="probability of a random action (default %(default)s)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--ahead", default="1,2,3", help="reaches in m, comma-separated (default %(default)s)")
    p.add_argument("--json", help="write the table here")
    args = p.parse_args(argv)
    try:
        ahead = tuple(float(v) for v in args.ahead.split(","))
    except ValueError:
        p.error(f"--ahead: comma-separated metres, got {args.ahead!r}")
    if args.envs < 4 or args.steps < 1 or not 0.0 <= args.eps <= 1.0 or min(ahead) <= 0:
        p.error("--envs must be >= 4, --steps >= 1, --eps in [0, 1] and every --ahead > 0")

    from terranav_jax.compilation_cache import enable_compilation_cache
    from terranav_jax.policies import EvalError

    enable_compilation_cache()
    try:
        res = probe(args.checkpoint, args.scenario, args.envs, args.steps, args.eps, args.seed, ahead)
    except EvalError as e:
        print(f"probe: {e}", file=sys.stderr)
        return 2
    print(format_table(res))
    if args.json:
        from terranav_jax.train.files import write_text

        write_text(Path(args.json), json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
