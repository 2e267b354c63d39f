"""Builds the MuJoCo model of the UGV world from `ugv.xml` and writes world data into it.

The XML beside this file is a template: height-field size, solver settings, camera field of
view and the number of obstacle slots are filled in here, so that the MJX model, the native
oracle (`to_mujoco`) and the renderer all come from one source.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
from pathlib import Path

import mujoco
import numpy as np

from terranav_jax.env.world import BOX, CYLINDER, HIDDEN_Z, HeightField, Obstacles

XML_PATH = Path(__file__).with_name("ugv.xml")

WHEEL_NAMES = ("fl", "rl", "fr", "rr")  # left wheels first, then right
WHEEL_RADIUS = 0.15
TRACK_WIDTH = 0.64  # lateral distance between left and right wheel centres
CHASSIS_HALF = (0.4, 0.25, 0.1)


@dataclasses.dataclass(frozen=True)
class ModelSpec:
    """Everything that changes the compiled model. Hashable: one MJX compile per spec."""

    nrow: int = 128
    ncol: int = 128
    half_x: float = 20.0
    half_y: float = 20.0
    z_max: float = 4.0
    base: float = 0.5
    n_cylinders: int = 6
    n_boxes: int = 4
    timestep: float = 0.02
    iterations: int = 4
    ls_iterations: int = 6
    fovy_deg: float = 60.0
    kv: float = 10.0  # wheel velocity servo gain (N m per rad/s)
    max_torque: float = 30.0  # N m per wheel

    @property
    def n_obstacles(self) -> int:
        return self.n_cylinders + self.n_boxes

    @property
    def obstacle_kinds(self) -> np.ndarray:
        return np.array([CYLINDER] * self.n_cylinders + [BOX] * self.n_boxes, np.int32)


def _obstacle_geoms(spec: ModelSpec) -> str:
    lines = []
    for i, kind in enumerate(spec.obstacle_kinds):
        if kind == CYLINDER:
            lines.append(
                f'    <geom name="obstacle{i}" class="obstacle" type="cylinder" size="0.3 1.0" '
                f'pos="0 0 {HIDDEN_Z}" material="pillar"/>'
            )
        else:
            lines.append(
                f'    <geom name="obstacle{i}" class="obstacle" type="box" size="0.5 0.5 0.5" '
                f'pos="0 0 {HIDDEN_Z}" material="box"/>'
            )
    return "\n".join(lines)


def model_xml(spec: ModelSpec) -> str:
    return XML_PATH.read_text().format(
        nrow=spec.nrow,
        ncol=spec.ncol,
        half_x=spec.half_x,
        half_y=spec.half_y,
        z_max=spec.z_max,
        base=spec.base,
        timestep=spec.timestep,
        iterations=spec.iterations,
        ls_iterations=spec.ls_iterations,
        fovy=spec.fovy_deg,
        kv=spec.kv,
        max_torque=spec.max_torque,
        obstacle_geoms=_obstacle_geoms(spec),
    )


@functools.lru_cache(maxsize=8)
def _compiled(spec: ModelSpec) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(model_xml(spec))


def load_model(spec: ModelSpec = ModelSpec()) -> mujoco.MjModel:
    """A fresh MjModel (a copy: callers may write hfield and obstacle data into it)."""
    return copy.copy(_compiled(spec))


def obstacle_geom_ids(model: mujoco.MjModel, n: int) -> np.ndarray:
    return np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"obstacle{i}") for i in range(n)])


def write_world(model: mujoco.MjModel, hf: HeightField, obstacles: Obstacles | None) -> None:
    """Writes one (unbatched) height field and obstacle set into a native model, in place."""
    z = np.asarray(hf.z, np.float64)
    hid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_HFIELD, "terrain")
    nrow, ncol = model.hfield_nrow[hid], model.hfield_ncol[hid]
    if z.shape != (nrow, ncol):
        raise ValueError(f"height field {z.shape} does not match the model's {(nrow, ncol)}")
    z_max = model.hfield_size[hid, 2]
    adr = model.hfield_adr[hid]
    model.hfield_data[adr : adr + nrow * ncol] = np.clip(z / z_max, 0.0, 1.0).ravel()
    if obstacles is None:
        return
    pos = np.asarray(obstacles.pos, np.float64)
    size = np.asarray(obstacles.size, np.float64)
    yaw = np.asarray(obstacles.yaw, np.float64)
    active = np.asarray(obstacles.active, bool)
    ids = obstacle_geom_ids(model, pos.shape[0])
    for i, gid in enumerate(ids):
        if gid < 0:
            raise ValueError(f"model has no obstacle slot {i}")
        model.geom_pos[gid] = pos[i] if active[i] else (0.0, 0.0, HIDDEN_Z)
        if model.geom_type[gid] == mujoco.mjtGeom.mjGEOM_CYLINDER:
            model.geom_size[gid] = (size[i, 0], size[i, 2], 0.0)
            model.geom_quat[gid] = (1.0, 0.0, 0.0, 0.0)
        else:
            model.geom_size[gid] = size[i]
            model.geom_quat[gid] = (np.cos(yaw[i] / 2), 0.0, 0.0, np.sin(yaw[i] / 2))
        # The compiler marked these geoms as sharing their body's frame, which would make
        # MuJoCo ignore the yaw written above: clear that. Keep the bounding radius and the
        # local AABB (mj_ray culls with it) right for the new size.
        model.geom_sameframe[gid] = 0
        half = size[i] if model.geom_type[gid] != mujoco.mjtGeom.mjGEOM_CYLINDER else (size[i, 0], size[i, 0], size[i, 2])
        model.geom_aabb[gid] = (0.0, 0.0, 0.0, *half)
        model.geom_rbound[gid] = float(np.linalg.norm(half))
