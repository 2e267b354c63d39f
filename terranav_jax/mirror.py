"""Left-right mirror symmetry of the task, and a policy that respects it.

Reflecting the world in the vehicle's x-z plane (y -> -y) maps every observation and action
of the task onto another valid one: the vehicle and its sensors lie on its centreline (the
depth camera and the lidar at y = 0, `env/ugv.xml`), the terrain generator draws left and right
alike, and the rewards read only distances and |roll|, |pitch|. So the optimal Q obeys
Q(s, a) = Q(mirror(s), mirror(a)). A trained network obeys it only as far as its data made it
(the shipped model's head prefers right turns near a pit whichever side the pit is on:
`docs/experiments.md`, 2026-12-22).

`mirrored(policy, actions)` acts on the mean of the two views,
``Q_sym(s, a) = (Q(s, a) + Q(mirror(s), mirror(a))) / 2``, which obeys the symmetry exactly (one
network, twice its forward pass; our addition, not the paper's: `evaluate --mirror`).

What the mirror does to each observation (`mirror_observation`):
- pose (..., 4) = (distance, goal bearing, speed, yaw rate): bearing and yaw rate change sign;
- depth (..., H, W) and rgb (..., H, W, 3): columns reversed (column 0 is the left, `camera`);
- points (..., N, 3) in the vehicle frame (x forward, y left): y changes sign; the mask stays;
- laser (..., beams) at symmetric angles (`laser`: -fov/2 .. +fov/2): beam order reversed.
An action (v, w) becomes (v, -w) (`mirror_permutation`).

Training on mirrored transitions (`learner.mirror: p`, train/dqn.py): each sampled transition is
replaced, with probability p, by its image (s, a, r, s') -> (mirror(s), mirror(a), r, mirror(s'))
(`mirror_transitions`), which is a transition of the mirrored world with the same reward and
ending. A frozen encoder's stored features cannot be reflected after the fact, so the actor
encodes the mirrored newest frame as well and the replay keeps those features under
`<module>~mirror` (`MIRROR_SUFFIX`); raw frames are reflected when sampled.
"""

from __future__ import annotations

import dataclasses

import numpy as np

# pose vector (d, theta, v, w): theta and w are signed about the vehicle's z
POSE_SIGNS = (1.0, -1.0, 1.0, -1.0)
MIRROR_SUFFIX = "~mirror"  # replay key of a frozen encoder's features of the mirrored frame


def mirror_observation(obs: dict) -> dict:
    """The observation of the mirrored world (module docstring). The points' mask passes
    through; a key without a known mirror image is a KeyError naming it."""
    import jax.numpy as jnp

    out = {}
    for k, v in obs.items():
        if k == "pose":
            out[k] = v * jnp.asarray(POSE_SIGNS, v.dtype)
        elif k == "depth":
            out[k] = v[..., ::-1]
        elif k == "rgb":
            out[k] = v[..., ::-1, :]
        elif k == "points":
            out[k] = v * jnp.asarray((1.0, -1.0, 1.0), v.dtype)
        elif k == "laser":
            out[k] = v[..., ::-1]
        elif k == "points_mask":
            out[k] = v
        else:
            raise KeyError(f"mirror_observation: no mirror image known for observation {k!r}")
    return out


def mirror_module_input(module: str, x):
    """The mirror image of one network module's input (`nets.qnet.OBS_KEY` names its
    observation), with or without batch and frame axes in front."""
    from terranav_jax.nets.qnet import OBS_KEY

    key = OBS_KEY[module]
    return mirror_observation({key: x})[key]


def mirror_transitions(batch: dict, key, prob: float, perm) -> dict:
    """A replay batch ({'obs', 'next_obs', 'action', ...}, observations keyed by module) with
    each transition replaced by its mirror image with probability `prob` (module docstring).
    A module whose `<module>~mirror` twin is in the batch (a frozen encoder's features) takes
    the twin; the others are reflected here. The twins leave the batch; reward, done and the
    rest pass through. perm: `mirror_permutation` of the action table, as an array."""
    import jax
    import jax.numpy as jnp

    flip = jax.random.uniform(key, batch["action"].shape) < prob

    def view(obs):
        out = {}
        for m, x in obs.items():
            if m.endswith(MIRROR_SUFFIX):
                continue
            image = obs[m + MIRROR_SUFFIX] if m + MIRROR_SUFFIX in obs else mirror_module_input(m, x)
            out[m] = jnp.where(flip.reshape(flip.shape + (1,) * (x.ndim - 1)), image.astype(x.dtype), x)
        return out

    action = jnp.where(flip, jnp.asarray(perm)[batch["action"]], batch["action"])
    return {**batch, "obs": view(batch["obs"]), "next_obs": view(batch["next_obs"]), "action": action}


def mirror_permutation(actions) -> np.ndarray:
    """(A,) int: index of each action's mirror image (v, -w). ValueError when the action set
    has an action without one (the set is then not symmetric and no mirrored policy exists)."""
    a = np.asarray(actions, np.float64)
    target = a * np.array([1.0, -1.0])
    d = np.abs(a[None, :, :] - target[:, None, :]).sum(-1)  # [i, j]: action j against i's mirror
    perm = d.argmin(1)
    missing = np.flatnonzero(d[np.arange(len(a)), perm] > 1e-5)
    if missing.size:
        v, w = a[missing[0]]
        raise ValueError(f"the action set is not left-right symmetric: ({v:g}, {w:g}) has no ({v:g}, {-w:g})")
    return perm


def mirrored(policy, actions):
    """`policy` acting on Q averaged with its mirror image's (module docstring). `actions`:
    the env's (A, 2) action table, which the permutation is computed from once."""
    import jax.numpy as jnp

    perm = jnp.asarray(mirror_permutation(actions))
    base = policy.apply

    def apply(params, obs, key, acts):
        return 0.5 * (base(params, obs, key, acts) + base(params, mirror_observation(obs), key, acts)[..., perm])

    return dataclasses.replace(policy, apply=apply, mirror=True,
                               cache_key=("mirror", tuple(np.asarray(actions).ravel().tolist()), policy.cache_key))
