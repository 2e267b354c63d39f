"""Is a scene solvable? For each episode's world, the shortest way from start to goal that keeps
`clearance` metres off every pit, boulder and solid, inside the field: a success bar on a scene
is fair only where such a way exists (issue 21's held-out scenes).

The footprints are the generator's own (`World.features`, `World.obstacles`): a boulder or pit
is a disc of its radius times max(aspect, 1 / aspect), a cylinder its radius, a box its corner
radius. Slopes and ponds are drivable and not blocked. The search is a shortest path on a
grid of `resolution` metres (Dijkstra, 8-connected), so a length is the grid path's, at most
~8 % over the true shortest. Worlds come from `evaluate` with the straight-to-the-goal policy:
the same worlds as any evaluation with that scenario, protocol, seed and episode count.

    python -m terranav_jax.report.feasibility --scenario heldout_pit_field [--episodes 100]
        [--seed 0] [--protocol fixed_seed] [--clearance 0.45] [--json out.json] [EVAL_JSON ...]

EVAL_JSON: evaluations of the same episodes (`evaluate --json`); their success is split by
whether a way exists and by the length of the detour.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

BOULDERS, PITS = 1, 2  # rows of World.features (terrain.SLOPES, BOULDERS, PITS, PONDS)
BOX = 1  # world.BOX


def blocked_grid(world: dict, i: int, clearance: float, resolution: float, half: float, border: float = 0.5):
    """(grid axis, bool grid [x, y]) of the cells of episode i's world closer than `clearance`
    to a footprint, or within `border` of the field's edge."""
    axis = np.arange(-half, half + 1e-9, resolution)
    X, Y = np.meshgrid(axis, axis, indexing="ij")
    blocked = np.zeros(X.shape, bool)

    def disc(x, y, reach):
        nonlocal blocked
        blocked |= (X - x) ** 2 + (Y - y) ** 2 < (reach + clearance) ** 2

    for kind in (BOULDERS, PITS):
        for x, y, radius, _amount, aspect, active in np.asarray(world["features"][i, kind]):
            if active > 0.5:
                disc(x, y, radius * max(aspect, 1.0 / aspect))
    for pos, size, kind, active in zip(*(np.asarray(world[k][i]) for k in
                                         ("obstacle_pos", "obstacle_size", "obstacle_kind", "obstacle_active"))):
        if active:
            disc(pos[0], pos[1], size[0] * (np.sqrt(2.0) if kind == BOX else 1.0))
    edge = X.shape[0] - 1 - int(round(border / resolution))
    idx = np.arange(X.shape[0])
    outside = (idx < int(round(border / resolution))) | (idx > edge)
    blocked[outside, :] = True
    blocked[:, outside] = True
    return axis, blocked


def shortest_way(world: dict, i: int, clearance: float = 0.45, resolution: float = 0.1, half: float = 20.0):
    """Length (m) of the shortest grid way from episode i's start to its goal, or None."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    axis, blocked = blocked_grid(world, i, clearance, resolution, half)
    n = axis.size

    def cell(p):
        x, y = np.clip(np.round((np.asarray(p[:2], float) + half) / resolution), 0, n - 1).astype(int)
        return x * n + y

    start, goal = cell(world["start"][i]), cell(world["goal"][i])
    free = ~blocked.ravel()
    free[start] = free[goal] = True  # the generator keeps both clear; the clearance may not
    ix, iy = np.divmod(np.arange(n * n), n)
    rows, cols, weights = [], [], []
    for a, b in ((1, 0), (0, 1), (1, 1), (1, -1)):  # each undirected edge once
        jx, jy = ix + a, iy + b
        ok = (jx < n) & (jy >= 0) & (jy < n)
        u, v = np.arange(n * n)[ok], (jx * n + jy)[ok]
        keep = free[u] & free[v]
        rows.append(u[keep]), cols.append(v[keep])
        weights.append(np.full(keep.sum(), resolution * (np.sqrt(2.0) if a and b else 1.0)))
    graph = coo_matrix((np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))), shape=(n * n, n * n))
    length = dijkstra(graph.tocsr(), directed=False, indices=start)[goal]
    return None if not np.isfinite(length) else float(length)


def feasibility(world: dict, clearance: float = 0.45, resolution: float = 0.1, half: float = 20.0) -> dict:
    """Per episode: `way` (bool), `length` (m, NaN without a way), `straight` (m), `detour`
    (length / straight)."""
    n = len(world["start"])
    lengths = np.array([np.nan if (L := shortest_way(world, i, clearance, resolution, half)) is None else L
                        for i in range(n)])
    straight = np.linalg.norm(np.asarray(world["goal"]) - np.asarray(world["start"])[:, :2], axis=1)
    return {"way": ~np.isnan(lengths), "length": lengths, "straight": straight, "detour": lengths / straight}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m terranav_jax.report.feasibility",
                                description="Is there a way around every pit, boulder and solid of a scene's worlds?")
    p.add_argument("evaluations", nargs="*", help="evaluation JSONs of the same episodes (`evaluate --json`)")
    p.add_argument("--scenario", required=True)
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--protocol", default="fixed_seed")
    p.add_argument("--clearance", type=float, default=0.45, help="metres kept off every footprint (default: "
                   "%(default)s, about the chassis' half-diagonal)")
    p.add_argument("--resolution", type=float, default=0.1, help="grid cell in metres (default %(default)s)")
    p.add_argument("--json", help="write the per-episode result here")
    args = p.parse_args(argv)
    if args.episodes < 1 or args.clearance < 0 or args.resolution <= 0:
        p.error("--episodes must be >= 1, --clearance >= 0 and --resolution > 0")
    evals = []
    for f in args.evaluations:
        try:
            data = json.loads(Path(f).read_text())
            evals.append((f, np.asarray(data["records"]["success"], bool)))
        except (OSError, ValueError, KeyError) as e:
            print(f"feasibility: {f}: not an evaluation JSON with per-episode records ({e})", file=sys.stderr)
            return 2
        if evals[-1][1].size != args.episodes or data.get("seed") != args.seed or data.get("protocol") != args.protocol:
            print(f"feasibility: {f}: not the same episodes (episodes, seed or protocol differ)", file=sys.stderr)
            return 2

    from terranav_jax.compilation_cache import enable_compilation_cache
    from terranav_jax.evaluate import EvalError, baseline_policy, evaluate

    enable_compilation_cache()
    try:
        worlds = evaluate(args.scenario, baseline_policy("straight"), args.episodes, args.seed, args.protocol,
                          keep=args.episodes).worlds
    except EvalError as e:
        print(f"feasibility: {e}", file=sys.stderr)
        return 2
    half = float(min(worlds["hf_half"][:2]))  # the field's half extents (x, y)
    out = feasibility(worlds, args.clearance, args.resolution, half)
    way = out["way"]
    print(f"{args.scenario} ({args.episodes} {args.protocol} episodes, seed {args.seed}), clearance {args.clearance} m: "
          f"a way in {way.mean():.2f} of them; detour (way / straight line) median "
          f"{np.nanmedian(out['detour']):.2f}, max {np.nanmax(out['detour']):.2f}" if way.any() else
          f"{args.scenario}: no way in any episode")
    for f, success in evals:
        line = f"  {f}: success {success.mean():.2f}"
        if (~way).any():
            line += f"; where no way exists {success[~way].mean():.2f} ({int((~way).sum())} episodes)"
        if way.any():
            short = way & (out["detour"] <= np.nanmedian(out["detour"]))
            line += (f"; detour at most the median {success[short].mean():.2f}, "
                     f"longer {success[way & ~short].mean():.2f}" if (way & ~short).any() else "")
        print(line)
    if args.json:
        from terranav_jax.train.files import write_json

        write_json(args.json, {"scenario": args.scenario, "episodes": args.episodes, "seed": args.seed,
                               "protocol": args.protocol, "clearance": args.clearance,
                               "resolution": args.resolution, **{k: v.tolist() for k, v in out.items()}})
    return 0


if __name__ == "__main__":
    sys.exit(main())
