"""One call per env step: the modalities a stage uses, and nothing else.

`sense(cfg, hf, obstacles, chassis_pos, chassis_xmat, key)` works on ONE env (unbatched; vmap
it, the heavy parts batch themselves in cache-sized chunks). It computes only the modalities
whose config is not None; because the config is static (hashable, pass it as a static
argument / close over it), a stage without the camera compiles no camera at all.

Returned dict (keys present only for enabled modalities):

* ``depth``  (H, W) float32 ray distances (m), `camera.DepthConfig`;
* ``d_obs``  () float32, always: the collision camera's band minimum (`collision.py`; the
  r_obs / r_col input and the collision termination of every method);
* ``points`` (N, 3) float32 P_C in the chassis frame (or the gravity-aligned heading frame,
  ``PointConfig.frame``), ``points_mask`` (N,) bool;
* ``laser``  (n_beams,) float32 ranges (m);
* ``rgb``    (H, W, 3) float32 in [0, 1].

Poses: ``chassis_pos`` (3,) and ``chassis_xmat`` (3, 3) world-from-chassis (MuJoCo's
``d.xpos`` / ``d.xmat`` of body ``chassis``). The camera and lidar poses follow from the
mounting constants `camera.CAMERA_POS` / `CAMERA_ROT` / `LIDAR_POS` (they match ugv.xml).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from terranav_jax.env.sensors.camera import DepthConfig, camera_pose, lidar_pose, obstacle_distance
from terranav_jax.env.sensors.collision import collision_camera, reads_band_of
from terranav_jax.env.sensors.depth import render_depth
from terranav_jax.env.sensors.laser import LaserConfig, laser_scan
from terranav_jax.env.sensors.points import PointConfig, local_points
from terranav_jax.env.sensors.shading import render_rgb

MODALITIES = ("depth", "points", "laser", "rgb")


def _default_kinds():
    from terranav_jax.env.model import ModelSpec

    return tuple(int(k) for k in ModelSpec().obstacle_kinds)


@dataclasses.dataclass(frozen=True)
class SensorConfig:
    depth: DepthConfig | None = None
    points: PointConfig | None = None
    laser: LaserConfig | None = None
    rgb: DepthConfig | None = None
    # d_obs's camera, present whatever the modalities (collision.py)
    collision: DepthConfig = dataclasses.field(default_factory=lambda: collision_camera(_default_kinds()))

    @staticmethod
    def make(modalities=("depth", "points"), preset: str = "cpu", obstacle_kinds=None) -> "SensorConfig":
        """Config for the given modalities. ``preset``: "cpu" (128 points) or "paper" (1024).

        ``obstacle_kinds``: the static kind of each obstacle slot (CYLINDER / BOX), e.g.
        ``tuple(spec.obstacle_kinds)`` of the env's ModelSpec; default: ModelSpec()'s. It
        lets each slot compute only its own solid; the Obstacles passed in must match it.
        """
        unknown = set(modalities) - set(MODALITIES)
        if unknown:
            raise ValueError(f"unknown modalities {sorted(unknown)}; choose from {MODALITIES}")
        if preset not in ("cpu", "paper"):
            raise ValueError(f"preset must be 'cpu' or 'paper', got {preset!r}")
        kinds = _default_kinds() if obstacle_kinds is None else tuple(int(k) for k in obstacle_kinds)
        cam = DepthConfig(obstacle_kinds=kinds)
        return SensorConfig(
            depth=cam if "depth" in modalities else None,
            points=(PointConfig.paper() if preset == "paper" else PointConfig.cpu()) if "points" in modalities else None,
            laser=LaserConfig(obstacle_kinds=kinds) if "laser" in modalities else None,
            rgb=cam if "rgb" in modalities else None,
            collision=collision_camera(kinds),
        )

    @property
    def modalities(self) -> tuple[str, ...]:
        return tuple(m for m in MODALITIES if getattr(self, m) is not None)

    def with_collision_range(self, max_range: float) -> "SensorConfig":
        """The same sensors with the collision camera cast only to ``max_range`` (at most its
        own): d_obs reads min(d_obs, max_range) (collision.py, "Range")."""
        r = min(float(max_range), self.collision.max_range)
        return dataclasses.replace(self, collision=dataclasses.replace(self.collision, max_range=r))

    def for_slots(self, slots) -> "SensorConfig":
        """The same sensors for worlds cut to the obstacle slots ``slots`` (indices into the slot
        kinds): each camera's and the laser's static kinds keep those slots' entries."""
        def cut(c):
            if c is None or c.obstacle_kinds is None:
                return c
            return dataclasses.replace(c, obstacle_kinds=tuple(c.obstacle_kinds[i] for i in slots))

        return dataclasses.replace(self, depth=cut(self.depth), rgb=cut(self.rgb), laser=cut(self.laser),
                                   collision=cut(self.collision))

    def on_flat_terrain(self) -> "SensorConfig":
        """The same sensors with every camera (depth, rgb, collision) on the exact ray-plane
        caster, for worlds whose height field is flat (`scenario.has_flat_terrain`); the same
        images to float rounding, at a fraction of the cost."""
        plane = lambda c: None if c is None else dataclasses.replace(c, method="plane")
        return dataclasses.replace(self, depth=plane(self.depth), rgb=plane(self.rgb), collision=plane(self.collision))


def sense(cfg: SensorConfig, hf, obstacles, chassis_pos, chassis_xmat, key=None) -> dict:
    """The enabled modalities for one env (see module doc). ``key`` feeds the point cloud's map
    noise / outliers and the optional depth noise; a fixed key is used when it is None."""
    chassis_pos = jnp.asarray(chassis_pos, jnp.float32)
    chassis_xmat = jnp.asarray(chassis_xmat, jnp.float32).reshape(3, 3)
    if key is None:
        key = jax.random.PRNGKey(0)
    k_depth, k_points = jax.random.split(key)
    out = {}
    cam_pos, cam_xmat = camera_pose(chassis_pos, chassis_xmat)
    if cfg.depth is not None:
        out["depth"] = render_depth(cfg.depth, hf, obstacles, cam_pos, cam_xmat, k_depth)
    if reads_band_of(cfg.depth, cfg.collision):
        out["d_obs"] = jnp.minimum(obstacle_distance(out["depth"], cfg.depth), cfg.collision.max_range)
    else:
        band = render_depth(cfg.collision, hf, obstacles, cam_pos, cam_xmat)
        out["d_obs"] = obstacle_distance(band, cfg.collision)
    if cfg.points is not None:
        out["points"], out["points_mask"] = local_points(cfg.points, hf, obstacles, chassis_pos, chassis_xmat, k_points)
    if cfg.laser is not None:
        out["laser"] = laser_scan(cfg.laser, hf, obstacles, *lidar_pose(chassis_pos, chassis_xmat))
    if cfg.rgb is not None:
        out["rgb"] = render_rgb(cfg.rgb, hf, obstacles, cam_pos, cam_xmat)
    return out
