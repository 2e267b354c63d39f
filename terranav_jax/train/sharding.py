"""Data-parallel placement of the env batch (and its replay buffer) over every device.

One mesh axis, `data`, over `jax.devices()` (all processes' devices after
`jax.distributed.initialize`). Arrays with an env axis are split along it; everything else
(parameters, optimiser state, target network, PRNG key, counters) is replicated:

  * env state (VecEnv's batched `State`): every leaf is (num_envs, ...)   -> P('data')
  * replay buffer rows: every per-env leaf is (T, num_envs, ...)         -> P(None, 'data')
    (replay.py is time-major: axis 0 is the ring row, axis 1 the env); `total` is replicated
  * the rest                                                              -> P()

The trainer's jitted `chunk` is compiled with these as its in/out shardings and GSPMD does
the rest: each device steps (and resets) its own envs and writes its own buffer columns,
the sampled batch is gathered from the sharded buffer (a masked local gather plus an
all-reduce of the batch, not an all-gather of the buffer) and constrained to P(None,
'data') over its batch axis when batch_size divides over the devices, so each device runs
the loss on its slice and the gradient of the replicated parameters is the cross-device
mean (an all-reduce XLA inserts; checked in the compiled HLO on 2 host devices). The program is the same one
as on one device, so sharded and unsharded training give the same numbers up to float
reassociation. Nothing here is CPU-specific: the same code runs on GPUs/TPUs and on a
multi-process cluster.
"""

from __future__ import annotations

import warnings
from typing import Any, Sequence

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

DATA = "data"


def resolve_devices(num_envs: int, devices: Any = "auto") -> list | None:
    """The devices to shard `num_envs` envs over, or None for the plain single-device path.

    devices: "auto" (every device when there are several and they divide num_envs, else one
    device with a warning), None / 1 (one device), an int n (the first n devices, which must
    divide num_envs) or a sequence of devices (idem).
    """
    if devices is None:
        return None
    explicit = devices != "auto"
    if devices == "auto":
        devs = list(jax.devices())
    elif isinstance(devices, (int, np.integer)):
        every = jax.devices()
        if not 1 <= int(devices) <= len(every):
            raise ValueError(f"devices={devices}: between 1 and the {len(every)} available device(s)")
        devs = list(every[: int(devices)])
    else:
        devs = list(devices)
    if len(devs) <= 1:
        return None
    if num_envs % len(devs):
        msg = (f"num_envs={num_envs} is not divisible by the {len(devs)} devices to shard the env "
               f"batch over; choose num_envs as a multiple of {len(devs)}")
        if explicit or jax.process_count() > 1:
            raise ValueError(msg)
        warnings.warn(msg + " (running on one device)", stacklevel=3)
        return None
    return devs


def make_mesh(devices: Sequence | None = None) -> Mesh:
    """A 1-D mesh with axis 'data' over `devices` (default: every device)."""
    devs = list(jax.devices() if devices is None else devices)
    return Mesh(np.asarray(devs, dtype=object), (DATA,))


def replicated(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, P())


def env_sharding(mesh: Mesh) -> NamedSharding:
    """Leading axis = env axis (VecEnv state, actions, per-env metrics)."""
    return NamedSharding(mesh, P(DATA))


def replay_sharding(mesh: Mesh) -> NamedSharding:
    """replay.py rows: (T, num_envs, ...), so the env axis is axis 1."""
    return NamedSharding(mesh, P(None, DATA))


def put(tree, shardings):
    """Place `tree` (host or device arrays) on `shardings` (a matching tree or a prefix of it).

    Uses `jax.device_put` where every target device is addressable and builds the global
    array from each process's copy otherwise (multi-process: every process passes the same
    values, as after restoring the same checkpoint)."""

    def one(x, s):
        if s.is_fully_addressable:
            return jax.device_put(x, s)
        host = np.asarray(x)
        return jax.make_array_from_callback(host.shape, s, lambda idx: host[idx])

    def sub(s, t):
        return jax.tree.map(lambda x: one(x, s), t)

    return jax.tree.map(sub, shardings, tree, is_leaf=lambda s: isinstance(s, jax.sharding.Sharding))


def device_count(x) -> int:
    """How many devices an array's shards live on."""
    return len({s.device for s in x.addressable_shards}) if isinstance(x, jax.Array) else 1
