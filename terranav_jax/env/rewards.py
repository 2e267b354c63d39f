"""Reward terms and terminations of the paper (eqs. 6-16, III-A-2-d), as pure functions.

Which terms are on is a per-stage setting (Table II): R1 = dis + target,
R2 = R1 + obs + col, R3 = R1 + rp, R = all five. A reward is named by a preset, optionally
followed by added terms: "R3+col" is R3 with the collision penalty (`terms_for`).
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp

PITS_ROW = 2  # World.features rows: slopes, boulders, pits, ponds (terrain.py)
TERMS = ("dis", "target", "obs", "col", "rp")
PRESETS = {
    "R1": ("dis", "target"),
    "R2": ("dis", "target", "obs", "col"),
    "R3": ("dis", "target", "rp"),
    "R": TERMS,
}


def terms_for(name: str) -> tuple[str, ...]:
    """The terms of a reward named "PRESET" or "PRESET+term+term..." (e.g. "R3+col"), in
    TERMS order. ValueError (one line, naming the unknown part) for anything else."""
    preset, *extra = str(name).split("+")
    if preset not in PRESETS:
        raise ValueError(f"unknown reward {name!r}: {preset!r} is not a preset ({', '.join(PRESETS)}); "
                         f"terms may follow as PRESET+term ({', '.join(TERMS)})")
    unknown = [t for t in extra if t not in TERMS]
    if unknown:
        raise ValueError(f"unknown reward {name!r}: {unknown[0]!r} is not a term ({', '.join(TERMS)})")
    chosen = set(PRESETS[preset]) | set(extra)
    return tuple(t for t in TERMS if t in chosen)


@dataclasses.dataclass(frozen=True)
class RewardConfig:
    terms: tuple[str, ...] = TERMS
    mu: float = 5.0  # eq. 9 magnification
    w: float = 0.2  # eq. 6-7 distance bin (m)
    r_goal: float = 1000.0  # eq. 10: 500 in the pose stage, 1000 in the image and point stages
    goal_radius: float = 1.0
    obs_far: float = 5.0  # eq. 11 band [collision_distance, obs_far)
    obs_mu: float = 3.0
    collision_distance: float = 0.8  # eq. 12 and the collision termination
    r_collision: float = -200.0
    rp_low_deg: float = 10.0  # eqs. 14-15
    rp_high_deg: float = 20.0
    overturn_deg: float = 30.0  # termination
    # Our addition, off by default (0 = the paper's reward): a terminal penalty on the step
    # that ends an episode by overturning, added to the rp term where that term is on. The
    # paper's R3 / R penalise tilt only (eqs. 13-15), so ending in a pit costs the agent no
    # more than the ~25 reward of the next 10 steps it forgoes at gamma = 0.9 (see README).
    r_overturn: float = 0.0
    # Our addition, off by default (0 = the paper's reward): shaping away from pits, which the
    # d_obs band cannot see (a pit's walls lie below the camera's horizon until a wheel is over
    # the rim), so eq. 11 pushes the agent off solids and boulders and nothing off pits.
    # -r_pit * e^(pit_far - d_pit) / obs_mu while d_pit < pit_far, d_pit the distance from the
    # chassis centre to the nearest pit's rim (0 inside); booked under the obs term, only where
    # that term is on. `pit_distance` reads it from the world, like the reward's goal distance.
    r_pit: float = 0.0
    pit_far: float = 3.0

    def __post_init__(self):
        unknown = set(self.terms) - set(TERMS)
        if unknown:
            raise ValueError(f"reward.terms: unknown term(s) {sorted(unknown)} (known: {TERMS})")


def r_dis(d_now, d_prev, mu=5.0, w=0.2):
    """eqs. 6-9: +mu per 0.2 m bin gained towards the goal, -mu per bin lost."""
    d_sub = jnp.floor(d_now / w) - jnp.floor(d_prev / w)  # int() truncation; distances are >= 0
    return jnp.where(d_sub < 0, mu * jnp.abs(d_sub), -mu * jnp.abs(d_sub))


def r_target(d_now, r_goal=1000.0, radius=1.0):
    return jnp.where(d_now < radius, r_goal, 0.0)


def r_obs(d_obs, near=0.8, far=5.0, mu=3.0):
    """eq. 11: -e^(5 - d_obs) / 3 inside [0.8, 5)."""
    return jnp.where((d_obs >= near) & (d_obs < far), -jnp.exp(far - d_obs) / mu, 0.0)


def r_col(d_obs, near=0.8, penalty=-200.0):
    return jnp.where(d_obs < near, penalty, 0.0)


def _tilt_penalty(angle_deg, low, high):
    a = jnp.abs(angle_deg)
    return jnp.where(a <= low, 0.0, jnp.where(a <= high, -2.0, -10.0))


def r_rp(roll_deg, pitch_deg, low=10.0, high=20.0):
    """eqs. 13-15: 0 / -2 / -10 each for roll and pitch."""
    return _tilt_penalty(roll_deg, low, high) + _tilt_penalty(pitch_deg, low, high)


def reward_terms(cfg: RewardConfig, d_now, d_prev, d_obs, roll_deg, pitch_deg):
    """Every term (off terms read 0) and their sum, eq. 16."""
    values = {
        "dis": r_dis(d_now, d_prev, cfg.mu, cfg.w),
        "target": r_target(d_now, cfg.r_goal, cfg.goal_radius),
        "obs": r_obs(d_obs, cfg.collision_distance, cfg.obs_far, cfg.obs_mu),
        "col": r_col(d_obs, cfg.collision_distance, cfg.r_collision),
        "rp": r_rp(roll_deg, pitch_deg, cfg.rp_low_deg, cfg.rp_high_deg),
    }
    values = {k: (v if k in cfg.terms else jnp.zeros_like(v)) for k, v in values.items()}
    return values, sum(values.values())


def pit_distance(features, xy):
    """Distance (m) from `xy` to the rim of the nearest active pit of `World.features` (0
    inside one; 1e3 without pits). A pit is the ellipse of semi-axes radius * aspect along x and
    radius / aspect along y (terrain._feature_patch); the distance is the lower bound
    (rho - radius) * min(aspect, 1 / aspect), rho the aspect-normalised distance to its centre:
    exact for round pits."""
    x, y, radius, _depth, aspect, active = (features[PITS_ROW, :, i] for i in range(6))
    rho = jnp.sqrt(((xy[0] - x) / aspect) ** 2 + ((xy[1] - y) * aspect) ** 2)
    d = jnp.maximum(rho - radius, 0.0) * jnp.minimum(aspect, 1.0 / aspect)
    return jnp.min(jnp.where(active > 0.5, d, 1e3))


def add_pit_shaping(cfg: RewardConfig, terms: dict, reward, d_pit):
    """cfg.r_pit's shaping (see RewardConfig), added to the obs term where that term is on.
    With r_pit = 0 (the paper) terms and reward pass through."""
    if not cfg.r_pit or "obs" not in cfg.terms:
        return terms, reward
    shaping = jnp.where(d_pit < cfg.pit_far, -cfg.r_pit * jnp.exp(cfg.pit_far - d_pit) / cfg.obs_mu, 0.0)
    return dict(terms, obs=terms["obs"] + shaping), reward + shaping


def add_overturn_penalty(cfg: RewardConfig, terms: dict, reward, overturn):
    """cfg.r_overturn on the step an episode ends by overturning, booked under the rp term
    (only where that term is on). With r_overturn = 0 (the paper) terms and reward pass through."""
    if not cfg.r_overturn or "rp" not in cfg.terms:
        return terms, reward
    penalty = jnp.where(overturn, jnp.float32(cfg.r_overturn), 0.0)
    return dict(terms, rp=terms["rp"] + penalty), reward + penalty

