"""The run's figures as PNG (matplotlib, Agg backend: no display needed).

- ``lambda2.png``: true lambda2, the weighted lambda2 of the reported A_ij and every
  robot's estimate over time (the paper's Fig. 7b);
- ``controls.png``: |u_c| and |u_n| per robot and the leader's id over time (Fig. 7a, c, d);
- ``fusion.png``: eq. (6) fusion of one pair's LoS distances and its partials against
  softmin, analytic (Fig. 6);
- ``map.png``: the world, every robot's trajectory and the true connectivity graph at a
  few instants (Fig. 5); ``snapshots.png`` shows those instants one panel each.

Sizes are fixed (``SIZES``, pixels) so a caller can check what it got.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from realm_swarm.config import ConfigError, load_config
from realm_swarm.edges import EdgeParams
from realm_swarm.plots.series import RunSeries, load
from realm_swarm.viz.logger import PALETTE
from realm_swarm.weights import fusion, softmin

log = logging.getLogger("realm.plot")

DPI = 100
SIZES: dict[str, tuple[int, int]] = {
    "lambda2.png": (1000, 450),
    "controls.png": (1000, 800),
    "fusion.png": (1000, 450),
    "map.png": (900, 900),
    "snapshots.png": (1600, 450),
}
"""(width, height) [px] of each figure."""
SNAPSHOTS = 4


def _colour(i: int) -> tuple[float, float, float]:
    c = PALETTE[i % PALETTE.shape[0]] / 255.0
    return float(c[0]), float(c[1]), float(c[2])


def _figure(name: str, rows: int = 1, cols: int = 1, **kw: Any) -> tuple[Figure, Any]:
    w, h = SIZES[name]
    return plt.subplots(rows, cols, figsize=(w / DPI, h / DPI), dpi=DPI, **kw)


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def lambda2_figure(s: RunSeries, path: Path) -> Path:
    """True, weighted and estimated lambda2 over sim time."""
    fig, ax = _figure("lambda2.png")
    for i in range(s.robots):
        ax.plot(s.t_s, s.lambda2_est[:, i], color=_colour(i), lw=1.0, alpha=0.8, label=f"estimate, robot {i}")
    ax.plot(s.t_s, s.weighted_lambda2, color="0.45", lw=1.5, ls="--", label="weighted (reported A_ij)")
    ax.plot(s.t_s, s.true_lambda2, color="k", lw=1.8, label="true (range + LoS graph)")
    ax.set_xlabel("sim time [s]")
    ax.set_ylabel("lambda2")
    ax.set_title("algebraic connectivity")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8, ncol=2, framealpha=0.8)
    fig.tight_layout()
    return _save(fig, path)


def controls_figure(s: RunSeries, path: Path) -> Path:
    """|u_c|, |u_n| per robot and the leader's id over sim time."""
    fig, axes = _figure("controls.png", 3, 1, sharex=True)
    for ax, data, label in ((axes[0], s.uc_norm, "|u_c| [m/s]"), (axes[1], s.un_norm, "|u_n| [m/s]")):
        for i in range(s.robots):
            ax.plot(s.t_s, data[:, i], color=_colour(i), lw=1.0, label=f"robot {i}")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    # |u_c| is the raw connectivity velocity (before the controller's bound); it scales with
    # 1/lambda2 near a split, so a linear axis would hide everything but the spikes.
    axes[0].set_yscale("symlog", linthresh=1e-2)
    axes[0].legend(loc="upper right", fontsize=8, ncol=min(s.robots, 5))
    axes[0].set_title("connectivity and navigation velocities")
    axes[2].step(s.t_s, s.leader, where="post", color="k")
    axes[2].set_ylabel("leader id")
    axes[2].set_yticks(range(s.robots))
    axes[2].set_ylim(-0.5, s.robots - 0.5)
    axes[2].set_xlabel("sim time [s]")
    axes[2].grid(alpha=0.3)
    fig.tight_layout()
    return _save(fig, path)


def fusion_figure(path: Path, params: EdgeParams | None = None, other: float = 1.0) -> Path:
    """Eq. (6) fusion f(d_ij, d_ji) and softmin with d_ji = ``other`` fixed, and their partials."""
    p = params or EdgeParams()
    a = np.linspace(-0.5, 4.0, 400)
    f, dfa, dfb = fusion(a, other, p.fusion_c)
    m, dma, dmb = softmin(a, other, p.softmin_beta)
    fig, (left, right) = _figure("fusion.png", 1, 2)
    left.plot(a, f, color="tab:blue", lw=2, label=f"fusion eq. (6), c = {p.fusion_c:g}")
    left.plot(a, m, color="tab:orange", lw=2, label=f"softmin, beta = {p.softmin_beta:g}")
    left.plot(a, np.minimum(a, other), color="0.5", ls=":", label="min")
    left.set_xlabel(f"d_ij (d_ji = {other:g})")
    left.set_ylabel("fused LoS distance")
    left.legend(fontsize=8)
    left.grid(alpha=0.3)
    right.plot(a, dfa, color="tab:blue", lw=2, label="fusion d/d d_ij")
    right.plot(a, dfb, color="tab:blue", lw=1.5, ls="--", label="fusion d/d d_ji")
    right.plot(a, dma, color="tab:orange", lw=2, label="softmin d/d d_ij")
    right.plot(a, dmb, color="tab:orange", lw=1.5, ls="--", label="softmin d/d d_ji")
    right.set_xlabel("d_ij")
    right.set_ylabel("partial derivative")
    right.legend(fontsize=8)
    right.grid(alpha=0.3)
    fig.suptitle("one pair: fused distance and its derivatives vs softmin")
    fig.tight_layout()
    return _save(fig, path)


def _draw_world(ax: Axes, world: Any) -> None:
    from sim_server.world import GridWorld, PolygonWorld

    if isinstance(world, PolygonWorld):
        x0, y0, x1, y1 = world.bounds
        ax.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], color="k", lw=1.0)
        for poly in world.obstacles:
            ax.fill(poly.vertices[:, 0], poly.vertices[:, 1], color="0.35", lw=0)
    elif isinstance(world, GridWorld):
        x0, y0, x1, y1 = world.bounds
        ax.imshow(np.where(world.obstacle, 0.35, 1.0), cmap="gray", vmin=0, vmax=1, origin="lower",
                  extent=(x0, x1, y0, y1), interpolation="nearest")


def _graph(ax: Axes, s: RunSeries, k: int, label: bool) -> None:
    pos = s.positions[k]
    for i, j in s.true_edges[k]:
        ax.plot([pos[i, 0], pos[j, 0]], [pos[i, 1], pos[j, 1]], color="k", lw=1.2, alpha=0.8)
    for i in range(s.robots):
        ax.plot(pos[i, 0], pos[i, 1], "o", ms=6, color=_colour(i), mec="k", mew=0.6)
    if label:
        x, y = np.nanmean(pos, axis=0)
        ax.annotate(f"t={s.t_s[k]:.0f}s", (x, y), xytext=(6, 6), textcoords="offset points", fontsize=8)


def snapshot_ticks(ticks: int, count: int = SNAPSHOTS) -> list[int]:
    """``count`` tick indices spread from the first to the last (distinct, sorted)."""
    return sorted({round(float(x)) for x in np.linspace(0, ticks - 1, count)})


def map_figure(s: RunSeries, world: Any, path: Path, title: str = "") -> Path:
    """World, trajectories and the true graph at ``SNAPSHOTS`` instants, on one map."""
    fig, ax = _figure("map.png")
    if world is not None:
        _draw_world(ax, world)
    for i in range(s.robots):
        ax.plot(s.positions[:, i, 0], s.positions[:, i, 1], color=_colour(i), lw=1.2, label=f"robot {i}")
    for k in snapshot_ticks(len(s.t_s)):
        _graph(ax, s, k, label=True)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    connected = float(np.mean(s.true_connected)) if len(s.true_connected) else 0.0
    ax.set_title(title or f"trajectories and LoS graph (connected {connected:.0%} of ticks)")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def snapshots_figure(s: RunSeries, world: Any, path: Path) -> Path:
    """One panel per instant: world, trajectories so far, robots and true edges."""
    ticks = snapshot_ticks(len(s.t_s))
    fig, axes = _figure("snapshots.png", 1, SNAPSHOTS)
    for n, ax in enumerate(np.atleast_1d(axes)):
        if n >= len(ticks):
            ax.axis("off")
            continue
        k = ticks[n]
        if world is not None:
            _draw_world(ax, world)
        for i in range(s.robots):
            ax.plot(s.positions[: k + 1, i, 0], s.positions[: k + 1, i, 1], color=_colour(i), lw=1.0)
        _graph(ax, s, k, label=False)
        ax.set_title(f"t = {s.t_s[k]:.1f} s, lambda2 = {s.true_lambda2[k]:.2f}", fontsize=9)
        ax.set_aspect("equal")
        ax.tick_params(labelsize=7)
    fig.tight_layout()
    return _save(fig, path)


def load_run_world(run_dir: Path) -> Any:
    """The world of ``run_dir/config.toml`` (relative map paths tried from the run dir, configs/ and .), or None."""
    from sim_server.sim import load_world

    cfg_path = run_dir / "config.toml"
    if not cfg_path.is_file():
        return None
    try:
        cfg = load_config(cfg_path)
    except ConfigError as exc:
        log.warning("%s: %s; the map is drawn without the world", cfg_path, exc)
        return None
    for base in (run_dir, Path.cwd() / "configs", Path.cwd()):
        try:
            return load_world(cfg, base).world
        except (OSError, ValueError):
            continue
    log.warning("world of %s not found; the map is drawn without it", cfg_path)
    return None


def render_run(run_dir: Path, out: Path | None = None) -> list[Path]:
    """Every figure of ``run_dir`` into ``out`` (default ``run_dir/plots``); returns the paths."""
    series = load(run_dir / "metrics.jsonl")
    out = out or run_dir / "plots"
    out.mkdir(parents=True, exist_ok=True)
    world = load_run_world(run_dir)
    return [
        lambda2_figure(series, out / "lambda2.png"),
        controls_figure(series, out / "controls.png"),
        fusion_figure(out / "fusion.png"),
        map_figure(series, world, out / "map.png"),
        snapshots_figure(series, world, out / "snapshots.png"),
    ]


def render_picture(run_dir: Path, path: Path) -> Path:
    """Only the map figure of ``run_dir``, to ``path`` (the README's picture)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    summary_path = run_dir / "summary.json"
    title = ""
    if summary_path.is_file():
        import json

        s = json.loads(summary_path.read_text())
        title = (f"{s.get('world', '')}: {s.get('robots')} robots, {s.get('sim_time_s', 0):.0f} s, "
                 f"goals {s.get('goals_reached')}/{s.get('goals_total')}, "
                 f"LoS-connected {float(s.get('connected_fraction') or 0):.0%} of ticks")
    return map_figure(load(run_dir / "metrics.jsonl"), load_run_world(run_dir), path, title)
