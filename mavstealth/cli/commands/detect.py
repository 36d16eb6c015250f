"""``mavstealth detect SCENARIO``: Pd against range for each radar, selected and exact model."""

from __future__ import annotations

import argparse
import json

import numpy as np
from rich.console import Console
from rich.table import Table

from mavstealth.physics import detection
from mavstealth.io.atomic import atomic_write_bytes, atomic_write_text
from mavstealth.model.errors import ScenarioError
from mavstealth.io.scenario_file import read_scenario
from mavstealth.model.scenario import DetectionModel
from mavstealth.cli.commands import COMMANDS


MAX_SUPPRESSION_DB = 300.0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "detect",
        help=COMMANDS["detect"],
        description="Pd against range of every radar of SCENARIO against the incoherent swarm "
        "(N UAVs of constant RCS) and, with --suppression-db, a formation that lowers the swarm "
        "RCS toward the radar. Shows the scenario's model next to the exact Marcum model.",
    )
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--ranges-km", default="5:100:5", help="START:STOP:STEP in km (default 5:100:5)")
    p.add_argument("--suppression-db", type=float, default=0.0,
                   help="swarm RCS relative to incoherent, dB (e.g. -10 for a formation)")
    p.add_argument("--model", choices=[m.value for m in DetectionModel], help="override the scenario's model")
    p.add_argument("--json", dest="json_out", help="also write the table as JSON to this file")
    p.add_argument("--plot", help="write a PNG of Pd against range to this file")
    p.set_defaults(func=run)


def parse_ranges_km(text: str) -> np.ndarray:
    try:
        start, stop, step = (float(v) for v in text.split(":"))
    except ValueError:
        raise ScenarioError("--ranges-km", text, "must be START:STOP:STEP in km, e.g. 5:100:5") from None
    if not (0 < start <= stop) or step <= 0 or (stop - start) / step > 10000:
        raise ScenarioError("--ranges-km", text, "needs 0 < START <= STOP, STEP > 0 and at most 10000 rows")
    return np.arange(start, stop + step / 2, step)


def run(args: argparse.Namespace) -> int:
    from mavstealth.io.atomic import check_output_file

    for option, path in (("--json", args.json_out), ("--plot", args.plot)):  # before any work
        if path is not None:
            check_output_file(path, option)
    scenario = read_scenario(args.scenario)
    ranges_km = parse_ranges_km(args.ranges_km)
    if not np.isfinite(args.suppression_db):
        raise ScenarioError("--suppression-db", args.suppression_db, "must be a finite number of dB")
    top_db = 10 * np.log10(scenario.swarm.uav_count)
    if not -MAX_SUPPRESSION_DB <= args.suppression_db <= top_db:
        raise ScenarioError("--suppression-db", args.suppression_db,
                            f"must be in [-{MAX_SUPPRESSION_DB:g}, {top_db:.2f}] dB: N = {scenario.swarm.uav_count} "
                            "UAVs add up coherently to at most N times the incoherent RCS")
    model = DetectionModel(args.model) if args.model else scenario.detection.model
    low = scenario.detection.albersheim_low_snr
    sw = scenario.swarm
    lam = sw.wavelength_m
    rcs_m2 = sw.uav_count * sw.uav_rcs_m2 * 10 ** (args.suppression_db / 10)
    console = Console()
    console.print(
        f"[bold]{scenario.name}[/]: {sw.uav_count} UAVs x {sw.uav_rcs_m2:g} m^2 at {sw.freq_hz / 1e9:g} GHz, "
        f"swarm RCS {rcs_m2:.3g} m^2 ({10 * np.log10(rcs_m2):.1f} dBsm, "
        f"{args.suppression_db:+.1f} dB rel. incoherent); model {model.value}, exact = marcum"
    )
    result = {"scenario": scenario.name, "model": model.value, "swarm_rcs_m2": rcs_m2,
              "ranges_km": ranges_km.tolist(), "radars": []}
    groups: dict[tuple, list] = {}
    for radar in scenario.radars:  # radars with equal parameters share one table
        key = (radar.tx_power_w, radar.gain_db, radar.bandwidth_hz, radar.noise_temp_k,
               radar.noise_figure_db, radar.losses_db, radar.pfa, radar.pulses)
        groups.setdefault(key, []).append(radar)
    for members in groups.values():
        radar = members[0]
        names = ", ".join(r.name for r in members)
        snr = detection.snr(radar, lam, ranges_km * 1e3, rcs_m2)
        pd_sel = detection.pd_model(snr, radar.pfa, radar.pulses, model, low)
        pd_exact = detection.pd_marcum(snr, radar.pfa, radar.pulses)
        valid = detection.albersheim_valid(pd_sel, radar.pfa, radar.pulses)
        table = Table(title=f"{names}: {radar.tx_power_w / 1e3:g} kW, {radar.gain_db:g} dB, "
                      f"{radar.bandwidth_hz / 1e6:g} MHz, Pfa {radar.pfa:g}, N {radar.pulses}")
        table.add_column("range km", justify="right")
        table.add_column("SNR dB", justify="right")
        table.add_column(f"Pd {model.value}", justify="right")
        table.add_column("Pd exact", justify="right")
        if model is DetectionModel.ALBERSHEIM:
            table.add_column("Albersheim valid")
        for i, r_km in enumerate(ranges_km):
            row = [f"{r_km:g}", f"{10 * np.log10(snr[i]):.1f}", f"{pd_sel[i]:.4g}", f"{pd_exact[i]:.4g}"]
            if model is DetectionModel.ALBERSHEIM:
                row.append("yes" if valid[i] else "no")
            table.add_row(*row)
        ranges = {}
        for pd in (0.1, 0.5, 0.9):
            try:
                ranges[str(pd)] = detection.range_for_pd(radar, lam, rcs_m2, pd, model, low) / 1e3
            except ValueError:  # not reached within the search interval: no range to show
                ranges[str(pd)] = None
        table.caption = ("range at Pd 0.1 / 0.5 / 0.9: "
                         + " / ".join("-" if v is None else f"{v:.1f}" for v in ranges.values()) + " km")
        console.print(table)
        result["radars"].append({"name": names, "snr_db": (10 * np.log10(snr)).tolist(),
                                 "pd": pd_sel.tolist(), "pd_exact": pd_exact.tolist(), "range_km_at_pd": ranges})
    if model is DetectionModel.ALBERSHEIM:
        console.print(
            f"Albersheim below its validity (Pd < 0.1) uses: {low.value}; raw formula floor "
            f"{detection.albersheim_floor(scenario.radars[0].pfa):.4f} at Pfa {scenario.radars[0].pfa:g}"
        )
    if args.json_out:
        atomic_write_text(args.json_out, json.dumps(result, indent=1))
    if args.plot:
        atomic_write_bytes(args.plot, _plot(result))
        console.print(f"wrote {args.plot}")
    return 0


def _plot(result: dict) -> bytes:
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for r in result["radars"]:
        (line,) = ax.plot(result["ranges_km"], r["pd"], label=f"{r['name']} ({result['model']})")
        ax.plot(result["ranges_km"], r["pd_exact"], "--", color=line.get_color(), alpha=0.6)
    ax.set_xlabel("range (km)")
    ax.set_ylabel("Pd")
    ax.set_title(f"{result['scenario']}: swarm RCS {result['swarm_rcs_m2']:.3g} m^2 (dashed: exact)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()
