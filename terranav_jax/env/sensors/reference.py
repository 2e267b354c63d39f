"""The reference per-pixel march (the issue's baseline and a second opinion in the tests).

Each ray takes ``n_steps`` uniform steps of max_range / n_steps from the camera to the maximum
range; at the first sample below the surface it bisects the last step ``n_bisections`` times
and reports the bracket's midpoint. Obstacles are the same analytic intersections as the fast
caster's. Thin features between two samples are missed (the depth-edge misses of the issue).

Written to be fast on XLA:CPU, so that the comparison is fair: the loops carry one value each
(the first step index below the surface; the bisection's lower end), so the gathered heights
have a single consumer and fuse into one loop body.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from terranav_jax.env.sensors.geometry import BIG, terrain_height


def march_terrain(hf, ox, oy, oz, dx, dy, dz, max_range: float, n_steps: int = 64, n_bisections: int = 5):
    """Ray distance of the first terrain hit (BIG if none) for unit rays, shape of dx."""
    step = max_range / n_steps

    def below(lam):
        return oz + lam * dz <= terrain_height(hf, ox + lam * dx, oy + lam * dy)

    def body(k, k_hit):
        lam = (k + 1).astype(jnp.float32) * step
        return jnp.where((k_hit == n_steps) & below(lam), k, k_hit)

    k_hit = jax.lax.fori_loop(0, n_steps, body, jnp.full(jnp.shape(dx), n_steps, jnp.int32))
    lo = k_hit.astype(jnp.float32) * step  # bracket [lo, lo + step]

    def bis(i, lo):
        half = step * jnp.exp2(-(i + 1).astype(jnp.float32))
        return jnp.where(below(lo + half), lo, lo + half)

    lo = jax.lax.fori_loop(0, n_bisections, bis, lo)
    return jnp.where(k_hit < n_steps, lo + 0.5 * step * 2.0 ** (-n_bisections), BIG)
