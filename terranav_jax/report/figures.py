"""The report's figures (matplotlib, Agg): reward curves (Figs. 6, 7), action space (Fig. 4),
top-down trajectories over the terrain (Fig. 8). Every function writes its PNG even when it
has no data (the figure then says so), so a report always has every figure file."""

from __future__ import annotations

import re
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Circle, Ellipse, Patch, Rectangle  # noqa: E402
from matplotlib.transforms import Affine2D  # noqa: E402

from terranav_jax import metrics as M  # noqa: E402

PATH_COLOURS = ("#1f4fd1", "#e0119b", "#ff7f0e", "#000000", "#7b2fbf", "#00a5b8", "#8c564b", "#6b8e23")
OUTCOME_MARKERS = {"success": ("*", "reached goal"), "collision": ("X", "collision"), "overturn": ("v", "overturn"),
                   "timeout": ("h", "timeout"), "out_of_bounds": ("p", "out of bounds"), "blowup": ("P", "blow-up")}
FEATURE_STYLE = {  # kind index in World.features -> (name, edge colour, line style, width)
    0: ("slope", "#555555", ":", 1.0),
    1: ("boulder", "#9acd32", "-", 2.2),
    2: ("pit", "#d62728", "-", 2.2),
    3: ("pond", "#1e90ff", "--", 1.6),
}
CYLINDER_COLOUR, BOX_COLOUR = "#2e7d32", "#20b2aa"


def _empty(path, title: str, message: str, size=(8, 4.5)):
    fig, ax = plt.subplots(figsize=size)
    ax.set_title(title)
    ax.text(0.5, 0.5, message, ha="center", va="center", fontsize=12, wrap=True, transform=ax.transAxes)
    ax.set_axis_off()
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


# ---------------------------------------------------------------- reward curves
def plot_reward_curves(curves: list[tuple[str, np.ndarray]], path, title: str, window: int = M.WINDOW,
                       span: tuple[int, int] | None = None, empty_message: str = "no run") -> Path:
    """Episode return against training episode: raw (faint) and `window`-episode trailing
    mean (bold), with each curve's convergence episode marked."""
    path = Path(path)
    curves = [(label, np.asarray(r, float)) for label, r in curves if np.asarray(r).size]
    if not curves:
        _empty(path, title, empty_message)
        return path
    fig, ax = plt.subplots(figsize=(9, 5))
    # one colour per algorithm, one line style per seed of it ("<algorithm> (seed <n>)" labels)
    groups = list(dict.fromkeys(re.sub(r" \(seed \d+\)$", "", label) for label, _ in curves))
    seen: dict[str, int] = {}
    for label, r in curves:
        group = re.sub(r" \(seed \d+\)$", "", label)
        c = PATH_COLOURS[groups.index(group) % len(PATH_COLOURS)]
        ls = ("-", "--", ":", "-.")[seen.setdefault(group, 0) % 4]
        seen[group] += 1
        x = np.arange(r.size)
        s = M.smooth(r, window)
        ax.plot(x, r, color=c, alpha=0.18, lw=0.8)
        conv = M.convergence(r, window)
        lab = label
        if conv["episode"] is not None:
            e = conv["episode"]
            ax.plot([e], [s[e]], "o", color=c, ms=8, mec="white", mew=1.5, zorder=5)
            lab += f" (converged at ep. {e}, value {conv['value']:.0f})"
        else:
            lab += " (not converged)"
        ax.plot(x, s, color=c, lw=2.2, ls=ls, label=lab)
    if span is not None:
        ax.axvspan(span[0], span[1], color="0.85", alpha=0.35, zorder=0, label=f"episodes {span[0]}-{span[1]} (Table VI)")
    ax.set_xlabel("training episode")
    ax.set_ylabel("episode return")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()
    handles.append(Line2D([], [], color="0.4", alpha=0.3, lw=1))
    labels.append(f"raw returns (faint); bold: {window}-episode trailing mean; dot: convergence")
    if len(curves) > 4:  # many curves: the legend beside the axes, not over the curves
        ax.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, framealpha=0.9)
    else:
        ax.legend(handles, labels, loc="best", fontsize=8, framealpha=0.9)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


# ---------------------------------------------------------------- action space
def plot_action_space(path) -> Path:
    """Fig. 4 through the action module's own plotting function."""
    from terranav_jax.actions import LatticeConfig, plot_lattice

    plot_lattice(LatticeConfig(), str(path))
    return Path(path)


# ---------------------------------------------------------------- trajectories
def _world_extent(world):
    hx, hy = float(world["hf_half"][0]), float(world["hf_half"][1])
    return hx, hy


def _draw_world(ax, world, extent_box=None):
    hx, hy = _world_extent(world)
    z = world["hf_z"]
    lo, hi = float(z.min()), float(z.max())
    if hi - lo < 0.5:  # flat ground: a fixed 0.5 m colour range, not a magnified rounding error
        mid = 0.5 * (lo + hi)
        lo, hi = mid - 0.25, mid + 0.25
    im = ax.imshow(z, origin="lower", extent=(-hx, hx, -hy, hy), cmap="gist_earth", interpolation="bilinear",
                   vmin=lo, vmax=hi)
    feats = world["features"]
    for kind, (_, colour, ls, lw) in FEATURE_STYLE.items():
        for f in feats[kind]:
            x, y, r, _amount, aspect, active = f
            if active < 0.5:
                continue
            ax.add_patch(Ellipse((x, y), 2 * r * aspect, 2 * r / aspect, fill=False, ec=colour, ls=ls, lw=lw, zorder=3))
    for pos, size, yaw, kind, active in zip(world["obstacle_pos"], world["obstacle_size"], world["obstacle_yaw"],
                                            world["obstacle_kind"], world["obstacle_active"]):
        if not active:
            continue
        if int(kind) == 0:  # cylinder: pillar or tree trunk
            ax.add_patch(Circle((pos[0], pos[1]), size[0], fc=CYLINDER_COLOUR, ec="black", lw=0.8, zorder=4))
        else:
            rect = Rectangle((pos[0] - size[0], pos[1] - size[1]), 2 * size[0], 2 * size[1], fc=BOX_COLOUR,
                             ec="black", lw=0.8, zorder=4)
            rect.set_transform(Affine2D().rotate_around(pos[0], pos[1], float(yaw)) + ax.transData)
            ax.add_patch(rect)
    s, g = world["start"], world["goal"]
    ax.add_patch(Circle((g[0], g[1]), 1.0, fill=False, ec="gold", lw=1.5, ls="--", zorder=5))
    ax.plot(g[0], g[1], marker="*", color="gold", mec="black", ms=16, zorder=7, ls="none")
    ax.plot(s[0], s[1], marker="o", color="lime", mec="black", ms=10, zorder=7, ls="none")
    ax.annotate("", xy=(s[0] + 1.5 * np.cos(s[2]), s[1] + 1.5 * np.sin(s[2])), xytext=(s[0], s[1]),
                arrowprops=dict(arrowstyle="->", color="black", lw=1.5), zorder=7)
    return im


def _outcome(record: dict) -> str:
    for k in ("success", "collision", "overturn", "out_of_bounds", "blowup", "timeout"):
        if record.get(k):
            return k
    return "timeout"


def plot_trajectories(panels: list[dict], path, title: str = "Trajectories", zoom_margin: float = 4.0) -> Path:
    """One panel per scene: the terrain height map with features, obstacles, start, goal
    and one path per policy.

    panels: [{"title": str, "world": {npz world arrays of ONE episode},
              "paths": [{"label": str, "xy": (L, 2), "outcome": str}]}]
    """
    path = Path(path)
    if not panels:
        _empty(path, title, "no evaluation with trajectories")
        return path
    n = len(panels)
    cols = min(3, n)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.6 * cols, 5.4 * rows + 0.9), squeeze=False)
    labels = []
    for p in panels:
        for q in p["paths"]:
            if q["label"] not in labels:
                labels.append(q["label"])
    colour = {lab: PATH_COLOURS[i % len(PATH_COLOURS)] for i, lab in enumerate(labels)}
    for ax, p in zip(axes.ravel(), panels):
        w = p["world"]
        im = _draw_world(ax, w)
        pts = [w["start"][:2], w["goal"][:2]] + [np.asarray(q["xy"])[:, :2] for q in p["paths"] if len(q["xy"])]
        pts = np.vstack([np.atleast_2d(a) for a in pts])
        lo, hi = pts.min(0) - zoom_margin, pts.max(0) + zoom_margin
        centre, half = (lo + hi) / 2, (hi - lo).max() / 2
        hx, hy = _world_extent(w)
        ax.set_xlim(max(-hx, centre[0] - half), min(hx, centre[0] + half))
        ax.set_ylim(max(-hy, centre[1] - half), min(hy, centre[1] + half))
        for q in p["paths"]:
            xy = np.asarray(q["xy"])
            if not len(xy):
                continue
            c = colour[q["label"]]
            marker, text = OUTCOME_MARKERS.get(q["outcome"], ("o", q["outcome"]))
            ax.plot(xy[:, 0], xy[:, 1], color=c, lw=2.4, zorder=6, label=f"{q['label']}: {text}")
            ax.plot(xy[-1, 0], xy[-1, 1], marker=marker, color=c, mec="white", ms=11, zorder=8, ls="none")
        ax.set_title(p["title"], fontsize=11)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_aspect("equal")
        ax.legend(loc="upper left", fontsize=7.5, framealpha=0.85)
        cb = fig.colorbar(im, ax=ax, shrink=0.82, pad=0.02)
        cb.formatter.set_useOffset(False)
        cb.update_ticks()
        cb.set_label("terrain height (m)")
    for ax in axes.ravel()[n:]:
        ax.set_axis_off()
    legend = [
        Line2D([], [], marker="o", color="lime", mec="black", ls="none", ms=9, label="start (arrow: heading)"),
        Line2D([], [], marker="*", color="gold", mec="black", ls="none", ms=13, label="goal (dashed: 1 m radius)"),
        *[Patch(fc="none", ec=c, ls=ls, lw=lw, label=name) for name, c, ls, lw in FEATURE_STYLE.values()],
        Patch(fc=CYLINDER_COLOUR, ec="black", label="pillar / tree trunk"),
        Patch(fc=BOX_COLOUR, ec="black", label="box"),
        *[Line2D([], [], marker=m, color="0.3", mec="white", ls="none", ms=9, label=f"path end: {t}")
          for m, t in OUTCOME_MARKERS.values()],
    ]
    fig.suptitle(title, fontsize=13)
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    # below the panels; bbox_inches="tight" grows the image to hold it
    fig.legend(handles=legend, loc="upper center", ncol=min(len(legend), 3 * cols), fontsize=8.5, frameon=True,
               bbox_to_anchor=(0.5, 0.0))
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return path


def episode_world(npz: dict, i: int) -> dict:
    """The world arrays of kept episode i from an evaluation's .npz."""
    out = {k: npz[k][i] for k in ("hf_z", "obstacle_pos", "obstacle_size", "obstacle_yaw", "obstacle_kind",
                                  "obstacle_active", "features", "start", "goal")}
    out["hf_half"] = npz["hf_half"]
    return out


def outcome_of(records: dict, i: int) -> str:
    return _outcome({k: v[i] for k, v in records.items() if isinstance(v, list) and len(v) > i})
