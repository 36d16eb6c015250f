"""The study's plots (matplotlib, PNG), from its tidy table's rows.

* ``study-maxpd.png``: max Pd of the stealth and the baseline plans against the positioning
  tolerance, one colour per band: the median over the layouts, the interquartile range shaded;
* ``study-range.png``: the detection-range reduction per band against the tolerance: ``1 -``
  the range at which the stealth path's worst expected RCS is seen, relative to the incoherent
  swarm's (``R ~ sigma^(1/4)``, eq. 6), median and interquartile range over the layouts;
* ``study-table2.png``: the paper's Table 2 beside ours (first sweep point).
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any, Sequence

import numpy as np


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    from mavstealth.io.atomic import atomic_write_bytes

    plt = _pyplot()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
    return path


def _by_band(rows: Sequence[dict[str, Any]], mode: str, key: str) -> dict[float, dict[float, list[float]]]:
    out: dict[float, dict[float, list[float]]] = {}
    for r in rows:
        if r["mode"] == mode and r[key] == r[key]:
            out.setdefault(float(r["freq_hz"]), {}).setdefault(float(r["tolerance_m"]), []).append(float(r[key]))
    return out


def _quartile_lines(per_tol: dict[float, list[float]], transform=lambda v: v):
    tols = np.array(sorted(per_tol))
    q = np.array([np.percentile(transform(np.asarray(per_tol[t])), [25, 50, 75]) for t in tols])
    return tols, q[:, 0], q[:, 1], q[:, 2]


def draw_max_pd(rows: Sequence[dict[str, Any]], path: str | Path, title: str | None = None) -> Path:
    """Max Pd, stealth (solid, IQR shaded) and baseline (dashed) against tolerance, per band."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    stealth, baseline = _by_band(rows, "stealth", "max_pd"), _by_band(rows, "baseline", "max_pd")
    colors = plt.cm.viridis(np.linspace(0.0, 0.85, max(1, len(stealth))))
    for color, f in zip(colors, sorted(stealth)):
        t, q1, med, q3 = _quartile_lines(stealth[f])
        ax.plot(1e3 * t, med, "-o", color=color, label=f"{f / 1e6:g} MHz stealth")
        ax.fill_between(1e3 * t, q1, q3, color=color, alpha=0.18, linewidth=0)
        if f in baseline:
            tb, _, medb, _ = _quartile_lines(baseline[f])
            ax.plot(1e3 * tb, medb, "--", color=color, alpha=0.8, label=f"{f / 1e6:g} MHz baseline")
    ax.set_xscale("log")
    ax.set_xlabel("positioning tolerance (mm, ball radius)")
    ax.set_ylabel("max Pd along the path")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    ax.set_title(title or "max Pd: stealth (median, IQR over layouts) vs baseline (dashed)")
    fig.tight_layout()
    return _save(fig, Path(path))


def draw_range(rows: Sequence[dict[str, Any]], path: str | Path, title: str | None = None) -> Path:
    """Detection-range reduction of the stealth formations per band against tolerance."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 4.4))
    stealth = _by_band(rows, "stealth", "range_ratio")
    colors = plt.cm.viridis(np.linspace(0.0, 0.85, max(1, len(stealth))))
    for color, f in zip(colors, sorted(stealth)):
        t, q1, med, q3 = _quartile_lines(stealth[f], lambda v: 100.0 * (1.0 - v))
        ax.plot(1e3 * t, med, "-o", color=color, label=f"{f / 1e6:g} MHz")
        ax.fill_between(1e3 * t, q1, q3, color=color, alpha=0.18, linewidth=0)
    ax.set_xscale("log")
    ax.set_xlabel("positioning tolerance (mm, ball radius)")
    ax.set_ylabel("detection range reduction (%)")
    ax.axhline(0.0, color="k", linewidth=0.6)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title or "detection range of the worst expected RCS on the stealth path vs incoherent")
    fig.tight_layout()
    return _save(fig, Path(path))


def draw_table2(study_doc: dict[str, Any], path: str | Path) -> Path:
    """Mean length and mean max Pd over the random layouts, ours beside the paper's Table 2."""
    plt = _pyplot()
    mean, paper = study_doc["table2_mean"], study_doc["paper_table2"]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(8, 3.6))
    x = np.arange(2)
    for ax, key, label in ((a1, "length_km", "mean length (km)"), (a2, "max_pd", "mean max Pd")):
        ours = [mean[m][key] for m in ("stealth", "baseline")]
        theirs = [paper[m][key] for m in ("stealth", "baseline")]
        ax.bar(x - 0.18, ours, 0.36, label="this planner")
        ax.bar(x + 0.18, theirs, 0.36, label="paper")
        ax.set_xticks(x, ["stealth", "baseline"])
        ax.set_ylabel(label)
        ax.grid(True, axis="y", alpha=0.3)
    a1.legend(fontsize=8)
    fig.suptitle(f"Table 2: {len(study_doc['layouts'])} random layouts (seed {study_doc['seed']}) vs the paper")
    fig.tight_layout()
    return _save(fig, Path(path))


def draw_study(rows: Sequence[dict[str, Any]], study_doc: dict[str, Any], out: str | Path) -> list[Path]:
    """Every plot the study's rows support, in ``out``; returns their paths."""
    out = Path(out)
    paths = []
    if len({r["point"] for r in rows}) > 1:
        paths.append(draw_max_pd(rows, out / "study-maxpd.png"))
        paths.append(draw_range(rows, out / "study-range.png"))
    if study_doc.get("layouts"):
        paths.append(draw_table2(study_doc, out / "study-table2.png"))
    return paths
