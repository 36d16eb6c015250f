"""Fig. 4-like figure: both trajectories over detection-probability maps, radars marked (PNG, Agg)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def draw_map(outcome, path: str | Path, title: str | None = None) -> Path:
    """Write a two-panel PNG: the baseline swarm's Pd map and the stealth formation map.

    Each panel shows the combined per-cell Pd (log scale), both planned trajectories (cell
    centers), the start, the goal and the radars.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    from mavstealth.io.atomic import atomic_write_bytes

    grid = outcome.grid
    cmap = outcome.cell_map
    scenario_radars = _radars(outcome)
    stealth_which = outcome.stealth.metrics.get("planned_with", "ideal")
    from mavstealth.planning.cost_map import CellStatus

    stealth_pd = cmap.combined(stealth_which).copy()
    # Cells the planner proved off every optimal path keep an unsynthesized default formation:
    # drawn grey rather than with that formation's (high) Pd.
    stealth_pd[cmap.status == CellStatus.PRUNED] = np.nan
    maps = [
        ("baseline swarm (incoherent)", cmap.combined("baseline")),
        (f"stealth formations ({stealth_which}); grey: not synthesized (off every optimal path)", stealth_pd),
    ]
    centers = grid.centers_km()
    extent = (0, grid.nx * grid.cell_size_km, 0, grid.ny * grid.cell_size_km)
    fig, axes = plt.subplots(1, 2, figsize=(13, 6.2), constrained_layout=True)
    norm = LogNorm(vmin=1e-4, vmax=1.0)
    for ax, (label, pd) in zip(axes, maps):
        img = np.ma.masked_invalid(np.clip(pd.reshape(grid.ny, grid.nx), 1e-4, 1.0))
        colors = matplotlib.colormaps["magma_r"].with_extremes(bad="0.82")
        im = ax.imshow(img, origin="lower", extent=extent, norm=norm, cmap=colors, interpolation="nearest")
        for plan, color, style in ((outcome.baseline, "tab:blue", "--"), (outcome.stealth, "tab:green", "-")):
            xy = np.array([c.center_m for c in plan.cells]) / 1e3
            m = plan.metrics
            ax.plot(xy[:, 0], xy[:, 1], style, color=color, lw=2.2,
                    label=f"{plan.mode}: {m['length_km']:.1f} km, max Pd {m['max_pd']:.3g}")
        for name, x, y in scenario_radars:
            ax.plot(x, y, "^", color="red", ms=9, mec="black")
            ax.annotate(name, (x, y), xytext=(5, 5), textcoords="offset points", fontsize=9,
                        bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.8))
        s, g = centers[grid.start_node], centers[grid.goal_node]
        ax.plot(*s, "o", color="white", mec="black", ms=8)
        ax.plot(*g, "*", color="gold", mec="black", ms=14)
        ax.set_title(f"Pd per cell: {label}", fontsize=9)
        ax.set_xlabel("x east (km)")
        ax.set_ylabel("y north (km)")
        ax.set_xlim(extent[0], extent[1])
        ax.set_ylim(extent[2], extent[3])
        ax.legend(loc="upper left", fontsize=8)
    fig.colorbar(im, ax=axes, shrink=0.85, label="detection probability (combined over radars)")
    if title:
        fig.suptitle(title)
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    path = Path(path)
    atomic_write_bytes(path, buf.getvalue())
    return path


def _radars(outcome) -> list[tuple[str, float, float]]:
    return [(r.name, r.x_km, r.y_km) for r in outcome.scenario.radars]
