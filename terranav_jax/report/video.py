"""A GIF or MP4 of one evaluated episode, rendered by MuJoCo's own renderer.

The world of the episode (height field, obstacles, goal) and its qpos trajectory come from
an evaluation's `.npz` sidecar. `UGVEnv.to_mujoco` turns the episode's first state into a
native (MjModel, MjData); each frame then sets qpos, runs `mj_forward` and renders with
`mujoco.Renderer` and a chase camera (free camera behind the vehicle, following its
heading). Needs an OpenGL backend: `MUJOCO_GL=egl` (set here if unset) works on CPU
machines through Mesa. GIF is written by imageio itself; MP4 needs its FFmpeg plugin
(`pip install -e ".[video]"`, imageio-ffmpeg).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np


def episode_state(env, world: dict, qpos0: np.ndarray):
    """An unbatched env `State` for `to_mujoco`: the episode's world and first qpos."""
    import jax.numpy as jnp
    import mujoco
    from mujoco import mjx

    from terranav_jax.env.terrain import World
    from terranav_jax.env.ugv_env import State
    from terranav_jax.env.world import HeightField, Obstacles

    half = world["hf_half"]
    hf = HeightField(z=jnp.asarray(world["hf_z"]), half_x=float(half[0]), half_y=float(half[1]), z_max=float(half[2]))
    obs = Obstacles(pos=jnp.asarray(world["obstacle_pos"]), size=jnp.asarray(world["obstacle_size"]),
                    yaw=jnp.asarray(world["obstacle_yaw"]), kind=jnp.asarray(world["obstacle_kind"]),
                    active=jnp.asarray(world["obstacle_active"]))
    w = World(hf=hf, obstacles=obs, start=jnp.asarray(world["start"]), goal=jnp.asarray(world["goal"]),
              features=jnp.asarray(world["features"]))
    data = mjx.put_data(env.mj_model, mujoco.MjData(env.mj_model), impl="jax")
    data = data.replace(qpos=jnp.asarray(qpos0, data.qpos.dtype))
    zero = jnp.zeros((), jnp.float32)
    return State(data=data, obs={}, reward=zero, done=jnp.zeros((), bool), metrics={}, info={"world": w})


VIDEO_SUFFIXES = (".gif", ".mp4")


def check_video_path(path) -> str | None:
    """Why `path` cannot be written as a video (unknown suffix, no MP4 writer), or None."""
    suffix = Path(path).suffix.lower()
    if suffix not in VIDEO_SUFFIXES:
        return f"{str(path)!r}: a video is a .gif or an .mp4, got {suffix or 'no suffix'!r}"
    if suffix == ".mp4":
        try:
            import imageio_ffmpeg  # noqa: F401
        except ImportError:
            return f"{str(path)!r}: MP4 needs imageio-ffmpeg (pip install -e \".[video]\"); or write a .gif"
    return None


def write_video(path, images, fps: int) -> None:
    """Frames (T, H, W, 3) uint8 to a looping GIF or an H.264 MP4, by the suffix of `path`."""
    import imageio.v3 as iio

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".mp4":
        iio.imwrite(path, images, plugin="FFMPEG", fps=fps, macro_block_size=8)
    else:
        iio.imwrite(path, images, extension=".gif", duration=int(1000 / fps), loop=0)


def _yaw(q):
    w, x, y, z = q[3], q[4], q[5], q[6]
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def render_episode(env, world: dict, qpos: np.ndarray, length: int, path, frames: int = 40,
                   width: int = 320, height: int = 240, fps: int = 10, distance: float = 4.5,
                   elevation: float = -22.0) -> dict:
    """Renders `frames` evenly spaced steps of one episode (qpos (T+1, nq), `length` steps)
    with a chase camera to a GIF or MP4 at `path` (by its suffix). Returns what was written."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    import mujoco

    length = int(max(1, min(length, qpos.shape[0] - 1)))
    m, d = env.to_mujoco(episode_state(env, world, qpos[0]))
    idx = np.unique(np.linspace(0, length, min(frames, length + 1)).round().astype(int))
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.distance, cam.elevation = distance, elevation
    images = []
    with mujoco.Renderer(m, height=height, width=width) as renderer:
        yaw_s = None
        for t in idx:
            d.qpos[:] = qpos[t]
            d.qvel[:] = 0.0
            mujoco.mj_forward(m, d)
            yaw = _yaw(qpos[t])
            # smooth the heading so the camera does not jitter on rough ground
            yaw_s = yaw if yaw_s is None else yaw_s + 0.5 * math.atan2(math.sin(yaw - yaw_s), math.cos(yaw - yaw_s))
            cam.lookat[:] = qpos[t, :3]
            cam.azimuth = math.degrees(yaw_s)
            renderer.update_scene(d, cam)
            images.append(renderer.render().copy())
    write_video(path, np.stack(images), fps)
    return {"path": str(path), "frames": len(images), "size": [width, height], "steps": idx.tolist()}
