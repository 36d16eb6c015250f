"""PNG figures of a run log, for ``mavstealth review --plot DIR``.

* ``trajectory.png``: the planned path(s) over the per-cell detection map(s), radars marked;
* ``formation_error.png``: each UAV's formation error over sim time against the tolerance line;
* ``separation.png``: the smallest inter-UAV distance over sim time against the required one;
* ``pd_along_path.png``: planned (ideal and under the tolerance), achieved and baseline Pd along
  the path;
* ``cell_pattern.png``: the swarm pattern ``|AF|^2/N`` of one planned cell over azimuth, its
  threat sectors shaded, beside the formation seen from above.

Figures use matplotlib's Agg canvas directly (no global backend switch). Each function
returns the path written, or raises ``LookupError`` naming what the log lacks for it.
"""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from mavstealth.io.atomic import atomic_write_bytes
from mavstealth.physics.scattering import directions, power_pattern
from mavstealth.runlog import schemas as rs
from mavstealth.runlog.review import RunLogContents

PD_FLOOR = 1e-6  # drawn floor of the log-scale Pd axes


def _save(fig: Figure, path: Path) -> Path:
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    atomic_write_bytes(path, buf.getvalue())
    return path


def plot_trajectory(c: RunLogContents, path: Path) -> Path:
    summaries = c.topic(rs.PLAN_SUMMARY)
    if not summaries:
        raise LookupError("no plan (/plan/summary) in the log")
    s = summaries[-1]
    maps = c.topic(rs.PLAN_DETECTION_MAP)
    radars = (c.topic(rs.PLAN_RADARS) or [{"radars": []}])[-1]["radars"]
    panels = maps[:2] if maps else [None]
    fig = Figure(figsize=(6.4 * len(panels), 6.0))
    for n, m in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), n + 1)
        if m is not None:
            pd = np.array([np.nan if v is None else v for v in m["pd"]], dtype=float).reshape(m["ny"], m["nx"])
            img = ax.imshow(np.log10(np.clip(pd, PD_FLOOR, 1.0)), origin="lower", cmap="magma_r", vmin=math.log10(PD_FLOOR),
                            vmax=0.0, extent=(0, m["width_m"] / 1e3, 0, m["height_m"] / 1e3), interpolation="nearest")
            fig.colorbar(img, ax=ax, shrink=0.8, label="log10 Pd per cell")
            ax.set_title(f"{s['scenario_name']}: detection map ({m['mode']})")
        else:
            ax.set_title(f"{s['scenario_name']}: planned paths")
        cell_km = (m["cell_size_m"] / 1e3) if m is not None else _cell_km(c)
        for p in s.get("paths", []):
            cells = np.array(p["cells"], dtype=float).reshape(-1, 2)
            xy = (cells + 0.5) * cell_km
            style = {"stealth": "-", "baseline": "--"}.get(p["mode"], ":")
            ax.plot(xy[:, 0], xy[:, 1], style, lw=2.0, label=f"{p['mode']} path ({p['length_km']:.1f} km)")
        for r in radars:
            ax.plot(r["position_m"][0] / 1e3, r["position_m"][1] / 1e3, "^", color="tab:red", ms=9, mec="k")
            ax.annotate(r["name"], (r["position_m"][0] / 1e3, r["position_m"][1] / 1e3), xytext=(4, 4),
                        textcoords="offset points", fontsize=8,
                        bbox={"boxstyle": "round,pad=0.15", "fc": "white", "alpha": 0.7, "lw": 0})
        ax.plot(*s["start_km"], "o", color="tab:green", ms=8, mec="k", label="start")
        ax.plot(*s["goal_km"], "*", color="gold", ms=13, mec="k", label="goal")
        ax.set_xlabel("east, km")
        ax.set_ylabel("north, km")
        ax.set_aspect("equal")
        ax.legend(loc="upper left", fontsize=8)
    return _save(fig, path)


def _cell_km(c: RunLogContents) -> float:
    parsed = json.loads(c.metadata.get(rs.META_SCENARIO, {}).get("parsed_json", "{}") or "{}")
    return float((parsed.get("region") or {}).get("cell_size_km", 5.0))


def plot_formation_error(c: RunLogContents, path: Path) -> Path:
    rows = c.topic(rs.SIM_FORMATION_ERROR)
    if not rows:
        raise LookupError("no formation error (/sim/formation_error) in the log")
    t = np.array([r["t_s"] for r in rows], dtype=float)
    n = max(len(r["error_m"]) for r in rows)
    err = np.full((len(rows), n), np.nan)
    for i, r in enumerate(rows):
        err[i, :len(r["error_m"])] = r["error_m"]
    tol = rows[-1]["tolerance_m"]
    fig = Figure(figsize=(10, 5))
    ax = fig.add_subplot(1, 1, 1)
    for u in range(n):
        ax.plot(t / 60.0, err[:, u] * 1e3, lw=0.6, alpha=0.7)
    ax.plot(t / 60.0, np.nanmax(err, axis=1) * 1e3, color="k", lw=1.2, label="max over UAVs")
    ax.axhline(tol * 1e3, color="tab:red", ls="--", lw=1.5, label=f"tolerance {tol * 1e3:.1f} mm")
    ax.set_xlabel("sim time, min")
    ax.set_ylabel("formation error, mm (max over each logged window)")
    ax.set_title(f"Formation error per UAV ({n} UAVs)")
    ax.set_ylim(bottom=0)
    ax.legend(loc="upper right")
    ax.grid(alpha=0.3)
    return _save(fig, path)


def plot_separation(c: RunLogContents, path: Path) -> Path:
    rows = c.topic(rs.SIM_SEPARATION)
    if not rows:
        raise LookupError("no separation (/sim/separation) in the log")
    t = np.array([r["t_s"] for r in rows], dtype=float)
    d = np.array([r["min_m"] for r in rows], dtype=float)
    fig = Figure(figsize=(10, 4))
    ax = fig.add_subplot(1, 1, 1)
    ax.plot(t / 60.0, d, lw=1.0, label="smallest distance between two UAVs")
    ax.axhline(rows[-1]["required_m"], color="tab:red", ls="--", label=f"required {rows[-1]['required_m']:g} m")
    ax.set_xlabel("sim time, min")
    ax.set_ylabel("distance, m")
    ax.set_ylim(bottom=0)
    ax.legend(loc="upper right")
    ax.grid(alpha=0.3)
    return _save(fig, path)


def plot_pd_along_path(c: RunLogContents, path: Path) -> Path:
    cells = c.topic(rs.PLAN_CELLS)
    if not cells:
        raise LookupError("no planned cells (/plan/cells) in the log")
    k = np.array([x["k"] for x in cells])
    fig = Figure(figsize=(10, 5))
    ax = fig.add_subplot(1, 1, 1)

    def draw(x, y, *args, **kw):
        ax.semilogy(x, np.clip(np.asarray(y, dtype=float), PD_FLOOR, 1.0), *args, **kw)

    draw(k, [x["pd_baseline"] for x in cells], ":", color="tab:orange", label="baseline (incoherent swarm)")
    draw(k, [x["pd_stealth"] for x in cells], "-", color="tab:blue", label="planned (ideal formation)")
    draw(k, [x["pd_stealth_expected"] for x in cells], "--", color="tab:purple", label="planned under the tolerance")
    achieved = c.topic(rs.SIM_CELLS)
    if achieved:
        draw([x["k"] for x in achieved], [x["pd_achieved"] for x in achieved], "o", color="tab:red", ms=3,
             label="achieved in the sim")
    ax.set_xlabel("cell along the path")
    ax.set_ylabel(f"combined Pd (clipped at {PD_FLOOR:g})")
    ax.set_title("Detection probability along the path")
    ax.grid(alpha=0.3, which="both")
    ax.legend(loc="best", fontsize=8)
    return _save(fig, path)


def default_cell(c: RunLogContents) -> int:
    """The planned cell the radars threaten most: highest baseline Pd among cells with radars."""
    cells = c.topic(rs.PLAN_CELLS)
    if not cells:
        raise LookupError("no planned cells (/plan/cells) in the log")
    threatened = [x for x in cells if x.get("radars")] or cells
    return int(max(threatened, key=lambda x: (x.get("pd_baseline") or 0.0, x.get("pd_stealth") or 0.0))["k"])


def _planned_cell(c: RunLogContents, k: int) -> dict:
    """Planned cell ``k`` of the log's ``/plan/cells``; ``LookupError`` when it has none."""
    cells = c.topic(rs.PLAN_CELLS)
    if not cells:
        raise LookupError("no planned cells (/plan/cells) in the log")
    by_k = {x["k"]: x for x in cells}
    if k not in by_k:
        raise LookupError(f"cell {k} is not on the planned path (cells 0..{len(cells) - 1})")
    return by_k[k]


def plot_cell_pattern(c: RunLogContents, path: Path, k: int | None = None) -> Path:
    """Polar pattern over azimuth, a zoom on each threat sector, and the formation from above."""
    k = default_cell(c) if k is None else int(k)
    cell = _planned_cell(c, k)
    summary = (c.topic(rs.PLAN_SUMMARY) or [{}])[-1]
    wavelength = summary.get("wavelength_m")
    if not wavelength:
        raise LookupError("no wavelength (/plan/summary) in the log")
    offsets = np.array(cell["offsets_m"], dtype=float).reshape(-1, 3)
    bits = np.array(cell["phase_bits"], dtype=float)
    n = len(offsets)
    sectors = cell.get("sectors", [])
    el = float(np.mean([(s["el_min_deg"] + s["el_max_deg"]) / 2.0 for s in sectors])) if sectors else 0.0

    def rel_db(az_deg, el_deg):
        power = power_pattern(offsets, directions(np.radians(az_deg), np.radians(el_deg)), wavelength, bits)
        return 10.0 * np.log10(np.maximum(power / n, 1e-6))

    az = np.linspace(0.0, 360.0, 3601)
    full = rel_db(az, el)
    shown = sectors[:4]
    fig = Figure(figsize=(5.2 * (2 + len(shown)), 5.2))
    ax = fig.add_subplot(1, 2 + len(shown), 1, projection="polar")
    floor = -40.0
    top = float(np.max(full)) - floor + 3.0
    ax.plot(np.radians(az), np.maximum(full, floor) - floor, lw=0.6)
    for s in sectors:
        a = np.radians(np.linspace(s["az_min_deg"], s["az_max_deg"], 50))
        ax.fill_between(a, 0, top, color="tab:red", alpha=0.25)
    ticks = np.arange(floor, np.max(full) + 10, 10.0)
    ax.set_yticks(ticks - floor)
    ax.set_yticklabels([f"{t:.0f}" for t in ticks], fontsize=7)
    ax.set_title(f"cell {k} ({cell['ix']}, {cell['iy']}): |AF|^2/N dB at elevation {el:.2f} deg\n"
                 f"planned {_db(cell.get('suppression_db'))}, under the tolerance "
                 f"{_db(cell.get('expected_suppression_db'))}; sectors shaded", fontsize=9)
    for j, s in enumerate(shown):
        axz = fig.add_subplot(1, 2 + len(shown), 2 + j)
        width = max(s["az_max_deg"] - s["az_min_deg"], 0.5)
        a = np.linspace(s["az_min_deg"] - width, s["az_max_deg"] + width, 1200)
        for e, style in ((s["el_min_deg"], "-"), (s["el_max_deg"], "--")):
            axz.plot(a, rel_db(a, e), style, lw=0.9, label=f"elevation {e:.2f} deg")
        axz.axvspan(s["az_min_deg"], s["az_max_deg"], color="tab:red", alpha=0.15, label="threat sector")
        inside = np.linspace(s["az_min_deg"], s["az_max_deg"], 400)
        mean_db = 10.0 * np.log10(np.mean(10.0 ** (rel_db(inside, el) / 10.0)))
        axz.axhline(mean_db, color="k", lw=0.8, ls=":", label=f"sector mean {mean_db:.1f} dB")
        axz.axhline(0.0, color="tab:orange", lw=0.8, label="incoherent (0 dB)")
        axz.set_xlabel("azimuth, deg (from east, counter-clockwise)")
        axz.set_ylabel("|AF|^2 / N, dB")
        axz.set_title(f"radar {s['radar']}: {s['range_min_m'] / 1e3:.1f}-{s['range_max_m'] / 1e3:.1f} km", fontsize=9)
        axz.legend(fontsize=7, loc="lower right")
        axz.grid(alpha=0.3)
    ax2 = fig.add_subplot(1, 2 + len(shown), 2 + len(shown))
    sc = ax2.scatter(offsets[:, 0], offsets[:, 1], c=offsets[:, 2], cmap="viridis", s=40,
                     marker="o", edgecolors=np.where(bits > 0, "r", "k"))
    fig.colorbar(sc, ax=ax2, label="up, m")
    ax2.set_aspect("equal")
    ax2.set_xlabel("east, m")
    ax2.set_ylabel("north, m")
    ax2.set_title(f"formation ({n} UAVs; red edge: phase bit 1)", fontsize=9)
    ax2.grid(alpha=0.3)
    return _save(fig, path)


def _db(x) -> str:
    return "n/a" if x is None else f"{x:.1f} dB"


PLOTS = {
    "trajectory.png": plot_trajectory,
    "formation_error.png": plot_formation_error,
    "separation.png": plot_separation,
    "pd_along_path.png": plot_pd_along_path,
}


def write_plots(c: RunLogContents, out_dir: str | Path, cell: int | None = None) -> tuple[list[Path], dict[str, str]]:
    """Write every figure the log has data for; returns ``(written, skipped name -> reason)``."""
    if cell is not None:
        _planned_cell(c, int(cell))  # a bad requested cell fails before any file is written
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    skipped: dict[str, str] = {}
    for name, fn in PLOTS.items():
        try:
            written.append(fn(c, out / name))
        except LookupError as exc:
            skipped[name] = str(exc)
    try:
        written.append(plot_cell_pattern(c, out / "cell_pattern.png", cell))
    except LookupError as exc:
        if cell is not None:
            raise
        skipped["cell_pattern.png"] = str(exc)
    return written, skipped


__all__ = ["PLOTS", "default_cell", "plot_cell_pattern", "plot_formation_error", "plot_pd_along_path",
           "plot_separation", "plot_trajectory", "write_plots"]
