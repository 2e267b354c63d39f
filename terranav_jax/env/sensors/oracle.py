"""MuJoCo's own ray caster as the oracle for the sensors (numpy, not jittable).

`mujoco_world` builds a native (MjModel, MjData) of one world + vehicle pose from the env's
model template (as `env.to_mujoco(state)` will). Rays are cast with `mujoco.mj_multiRay`
excluding the vehicle: the chassis body through ``bodyexclude`` and the wheels (child bodies)
by moving their geoms to geom group 3, which the oracle's ``geomgroup`` leaves out. (For the
forward camera the wheels are out of view anyway; for downward checks they would not be.)
"""

from __future__ import annotations

import mujoco
import numpy as np

from terranav_jax.env.model import WHEEL_NAMES, ModelSpec, load_model, obstacle_geom_ids, write_world
from terranav_jax.env.sensors.camera import DepthConfig, pixel_rays

ORACLE_GROUPS = np.array([1, 1, 1, 0, 1, 1], np.uint8)  # everything but group 3 (the wheels)


def xmat_to_quat_np(R):
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(R, np.float64).reshape(9))
    return q


def mujoco_world(hf, obstacles, chassis_pos, chassis_xmat, spec: ModelSpec | None = None):
    if spec is None:
        nrow, ncol = np.asarray(hf.z).shape
        spec = ModelSpec(nrow=nrow, ncol=ncol, half_x=hf.half_x, half_y=hf.half_y, z_max=hf.z_max)
    m = load_model(spec)
    write_world(m, hf, obstacles)
    # The compiler marks the obstacle geoms (identity quat in the template) as sharing their
    # body's rotation (geom_sameframe), which makes MuJoCo ignore the yaw written into
    # geom_quat. Clear it so yawed boxes are seen as yawed. (Reported to the env owner.)
    # Likewise mj_ray culls with geom_aabb, which write_world leaves at the template's size.
    ids = obstacle_geom_ids(m, m.ngeom)
    for gid in ids[ids >= 0]:
        m.geom_sameframe[gid] = 0
        sz = m.geom_size[gid]
        half = (sz[0], sz[0], sz[1]) if m.geom_type[gid] == mujoco.mjtGeom.mjGEOM_CYLINDER else tuple(sz)
        m.geom_aabb[gid] = (0.0, 0.0, 0.0) + half
    for w in WHEEL_NAMES:
        m.geom_group[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"wheel_{w}")] = 3
    d = mujoco.MjData(m)
    d.qpos[:3] = np.asarray(chassis_pos, np.float64)
    d.qpos[3:7] = xmat_to_quat_np(chassis_xmat)
    mujoco.mj_forward(m, d)
    return m, d


def chassis_id(m):
    return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "chassis")


def cast(m, d, origin, dirs, cutoff=1e6):
    """Distances (NaN where nothing is hit) of rays from ``origin`` along unit ``dirs`` (n, 3)."""
    dirs = np.ascontiguousarray(np.asarray(dirs, np.float64).reshape(-1, 3))
    n = dirs.shape[0]
    dist = np.zeros(n)
    gid = np.zeros(n, np.int32)
    mujoco.mj_multiRay(m, d, np.asarray(origin, np.float64), dirs.reshape(-1), ORACLE_GROUPS, 1, chassis_id(m), gid, dist, None, n, cutoff)
    return np.where(dist < 0, np.nan, dist), gid


def cast_each(m, d, origins, dirs):
    """mj_ray per ray for different origins (n, 3), dirs (n, 3)."""
    out = np.full(len(origins), np.nan)
    gid = np.zeros(1, np.int32)
    cid = chassis_id(m)
    for i, (o, v) in enumerate(zip(np.asarray(origins, np.float64), np.asarray(dirs, np.float64))):
        r = mujoco.mj_ray(m, d, o, v, ORACLE_GROUPS, 1, cid, gid)
        out[i] = r if r >= 0 else np.nan
    return out


def camera_pose_mj(m, d, name="depth"):
    cid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, name)
    return d.cam_xpos[cid].copy(), d.cam_xmat[cid].reshape(3, 3).copy()


def mujoco_depth(cfg: DepthConfig, m, d, name="depth"):
    """The oracle depth image: mj_ray along every pixel ray of camera ``name``, clipped."""
    pos, R = camera_pose_mj(m, d, name)
    dirs = pixel_rays(cfg).reshape(-1, 3).astype(np.float64) @ R.T
    dist, _ = cast(m, d, pos, dirs)
    return np.minimum(np.nan_to_num(dist, nan=cfg.max_range), cfg.max_range).reshape(cfg.rendered_rows, cfg.width)
