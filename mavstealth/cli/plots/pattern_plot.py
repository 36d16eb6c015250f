"""PNG plots of a formation's scattering pattern with the threat sectors shaded (the paper's Fig. 5/6).

Two panels: a polar azimuth cut of the paper's normalized pattern ``S = |AF|^2 / max |AF|^2`` in
dB at the sectors' lowest and highest elevation, the sectors shaded as wedges; and an
azimuth-elevation map of ``|AF|^2 / N`` (dB relative to incoherent) around the sectors (their
azimuth hull +-15 deg, the elevations they span and a little more), with the sectors outlined.
Uses matplotlib's Agg backend; returns PNG bytes (the caller writes them atomically).
"""

from __future__ import annotations

import io
import math

import numpy as np

from mavstealth.physics import scattering
from mavstealth.physics.formation import FormationResult, FormationSpec, Sector

FLOOR_DB = -40.0  # lowest value drawn in the polar cut


def azimuth_cut(result: FormationResult, wavelength_m: float, el_rad: float, n_az: int = 18000):
    """(az_rad (n_az,), S (n_az,)): the normalized pattern along one elevation."""
    az = np.linspace(0.0, 2.0 * math.pi, n_az, endpoint=False)
    dirs = scattering.directions(az, np.full_like(az, el_rad))
    power = scattering.power_pattern(result.offsets_m, dirs, wavelength_m, result.phase_bits)
    peak = result.uav_count * 10.0 ** (result.peak_rel_db / 10.0)
    return az, scattering.normalized_pattern(power, max(peak, float(power.max())))


def pattern_png(spec: FormationSpec, result: FormationResult, sectors, title: str | None = None,
                dpi: int = 110) -> bytes:
    """The two-panel figure as PNG bytes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sectors = (sectors,) if isinstance(sectors, Sector) else tuple(sectors)
    lam = spec.wavelength_m
    el_lo = min(min(s.el_min_rad, s.el_max_rad) for s in sectors)
    el_hi = max(max(s.el_min_rad, s.el_max_rad) for s in sectors)
    fig = plt.figure(figsize=(13, 5.6))
    ax = fig.add_subplot(1, 2, 1, projection="polar")
    cuts = [el_lo] if el_hi == el_lo else [el_lo, el_hi]
    for el, style in zip(cuts, ("-", "--")):
        az, s_norm = azimuth_cut(result, lam, el)
        s_db = np.maximum(10.0 * np.log10(np.maximum(s_norm, 1e-12)), FLOOR_DB)
        ax.plot(az, s_db - FLOOR_DB, style, lw=0.6, label=f"el {math.degrees(el):.2f} deg")
    for i, s in enumerate(sectors):
        span = s.az_max_rad - s.az_min_rad
        ax.bar(s.az_min_rad + span / 2, -FLOOR_DB, width=max(span, math.radians(0.3)), bottom=0.0,
               color="tab:red", alpha=0.3, label="threat sectors" if i == 0 else None)
    ticks = np.arange(FLOOR_DB, 0.1, 10.0)
    ax.set_yticks(ticks - FLOOR_DB)
    ax.set_yticklabels([f"{t:.0f}" for t in ticks], fontsize=7)
    ax.set_ylim(0, -FLOOR_DB)
    ax.set_title("normalized pattern S (dB), azimuth cut", fontsize=10)
    ax.legend(loc="lower left", bbox_to_anchor=(-0.15, -0.12), fontsize=8)

    ax2 = fig.add_subplot(1, 2, 2)
    top = max(el_hi + 0.5 * max(el_hi - el_lo, math.radians(0.5)), math.radians(2.0))
    bottom = min(el_lo, 0.0)
    # azimuths: the hull of the sectors with 15 deg either side (the whole circle if that is wider)
    a_lo = min(s.az_min_rad for s in sectors) - math.radians(15.0)
    a_hi = max(s.az_max_rad for s in sectors) + math.radians(15.0)
    if a_hi - a_lo >= 2 * math.pi:
        a_lo, a_hi = 0.0, 2 * math.pi
    az = np.linspace(a_lo, a_hi, 2400)
    el = np.linspace(bottom, top, 80)
    azg, elg = np.meshgrid(az, el, indexing="xy")
    dirs = scattering.directions(azg, elg).reshape(-1, 3)
    rel = scattering.relative_to_incoherent(
        scattering.power_pattern(result.offsets_m, dirs, lam, result.phase_bits), result.uav_count
    ).reshape(elg.shape)
    mesh = ax2.pcolormesh(np.degrees(az), np.degrees(el), 10.0 * np.log10(np.maximum(rel, 1e-6)),
                          cmap="viridis", vmin=-30, vmax=12, shading="auto")
    fig.colorbar(mesh, ax=ax2, label="|AF|^2 / N (dB rel. incoherent)")
    for s in sectors:
        for shift in (0.0, -2 * math.pi, 2 * math.pi):
            a0 = math.degrees(s.az_min_rad + shift)
            a1 = math.degrees(s.az_max_rad + shift)
            e0, e1 = math.degrees(s.el_min_rad), math.degrees(s.el_max_rad)
            ax2.plot([a0, a1, a1, a0, a0], [e0, e0, e1, e1, e0], color="red", lw=1.5)
    ax2.set_xlim(math.degrees(a_lo), math.degrees(a_hi))
    ax2.set_ylim(math.degrees(bottom), math.degrees(top))
    ax2.set_xlabel("azimuth (deg, from east counter-clockwise)")
    ax2.set_ylabel("elevation (deg)")
    ax2.set_title("swarm RCS relative to incoherent; sectors in red", fontsize=10)
    fig.suptitle(title or (
        f"{result.uav_count} UAVs, sector mean {result.sector_mean_rel_db:.1f} dB rel. incoherent, "
        f"S = {result.sector_mean_S:.4f}, peak {result.peak_rel_db:.1f} dB, "
        f"min separation {result.min_separation_m:.2f} m ({result.method})"), fontsize=10, y=1.03)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()
