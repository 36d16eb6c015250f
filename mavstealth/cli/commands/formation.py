"""``mavstealth formation SCENARIO --sector ...``: synthesize one formation against threat sectors."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from mavstealth.cli.commands import COMMANDS
from mavstealth.io.atomic import atomic_write_bytes, atomic_write_text, check_output_dir
from mavstealth.model.errors import ScenarioError
from mavstealth.physics.formation import FormationResult, FormationSpec, Objective, Sector, synthesize
from mavstealth.io.scenario_file import read_scenario
from mavstealth.model.scenario import FormationMethod, Scenario

FORMATION_FORMAT = "mavstealth-formation"
FORMATION_FORMAT_VERSION = 1
DEFAULT_ELEVATION_DEG = (0.0, 1.0)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "formation",
        help=COMMANDS["formation"],
        description="Synthesize UAV offsets (and phase bits, if the scenario uses them) inside the "
        "scenario's formation box that minimize the swarm RCS over the given threat sectors, with the "
        "minimum 3D separation as a hard constraint. Prints the figures, writes DIR/formation.json and "
        "DIR/pattern.png.",
    )
    p.add_argument("scenario", help="scenario TOML file (swarm size, frequency, box, separation, tolerance)")
    p.add_argument("--sector", action="append", required=True, metavar="AZMIN:AZMAX[:ELMIN:ELMAX]",
                   help="threat sector in degrees, azimuth from east counter-clockwise (AZMAX may exceed "
                   "360 to wrap), elevation above the horizon (default 0:1); repeatable")
    p.add_argument("--method", choices=[m.value for m in FormationMethod],
                   help="lbfgs (default of the scenario) or ga (the paper's genetic algorithm)")
    p.add_argument("--objective", choices=list(Objective.ALL), default=Objective.MEAN,
                   help="minimize the sector mean (default) or its smooth maximum")
    p.add_argument("--starts", type=int, help="L-BFGS starts (default: scenario [formation])")
    p.add_argument("--iterations", type=int, help="L-BFGS iterations per start (default: scenario)")
    p.add_argument("--generations", type=int, help="GA generations (default: scenario, 300)")
    p.add_argument("--population", type=int, help="GA population (default: scenario, 60)")
    p.add_argument("--phase-bits", action=argparse.BooleanOptionalAction, default=None,
                   help="optimize the 0/180 deg phase bits too (default: scenario swarm.phase_bits)")
    p.add_argument("--zenith", action="store_true",
                   help="align the main lobe to the zenith: max |AF|^2 = N^2 exactly, so the paper's S "
                   "halves, at the cost of ~0.5 dB of sector suppression")
    p.add_argument("--seed", type=int, help="random seed (default: scenario [formation] seed)")
    p.add_argument("--out", default="formation-out", metavar="DIR",
                   help="output directory for formation.json and pattern.png (default formation-out)")
    p.set_defaults(func=run)


def parse_sector(text: str) -> Sector:
    """``AZMIN:AZMAX[:ELMIN:ELMAX]`` in degrees -> :class:`Sector` (errors name the option and value)."""
    allowed = "must be AZMIN:AZMAX or AZMIN:AZMAX:ELMIN:ELMAX in degrees, e.g. 0:20 or 63:67:0:1"
    parts = text.split(":")
    if len(parts) not in (2, 4):
        raise ScenarioError("--sector", text, allowed)
    try:
        values = [float(v) for v in parts]
    except ValueError:
        raise ScenarioError("--sector", text, allowed) from None
    if not all(math.isfinite(v) for v in values):
        raise ScenarioError("--sector", text, "values must be finite numbers")
    az0, az1 = values[:2]
    el0, el1 = values[2:] if len(values) == 4 else DEFAULT_ELEVATION_DEG
    if az1 < az0:
        raise ScenarioError("--sector", text, f"AZMAX {az1:g} must be >= AZMIN {az0:g} (add 360 to wrap through east)")
    if az1 - az0 > 360:
        raise ScenarioError("--sector", text, "the azimuth span must be at most 360 deg")
    if not (-360 <= az0 <= 360 and -360 <= az1 <= 720):
        raise ScenarioError("--sector", text, "azimuths must lie in [-360, 720] deg")
    if el1 < el0:
        raise ScenarioError("--sector", text, f"ELMAX {el1:g} must be >= ELMIN {el0:g}")
    if not (-90 <= el0 <= 90 and -90 <= el1 <= 90):
        raise ScenarioError("--sector", text, "elevations must lie in [-90, 90] deg")
    return Sector.from_deg(az0, az1, el0, el1)


def _positive(name: str, value: int | None, default: int, lo: int = 1) -> int:
    if value is None:
        return default
    if value < lo:
        raise ScenarioError(name, value, f"must be an integer >= {lo}")
    return value


def run(args: argparse.Namespace) -> int:
    scenario = read_scenario(args.scenario)
    check_output_dir(args.out)  # before the synthesis
    sectors = [parse_sector(t) for t in args.sector]
    cfg = scenario.formation
    method = FormationMethod(args.method) if args.method else cfg.method
    starts = _positive("--starts", args.starts, cfg.starts)
    iterations = _positive("--iterations", args.iterations, cfg.iterations)
    generations = _positive("--generations", args.generations, cfg.generations)
    population = _positive("--population", args.population, cfg.population, 4)
    seed = _positive("--seed", args.seed, cfg.seed, 0)
    spec = FormationSpec.from_swarm(scenario.swarm)
    if args.phase_bits is not None:
        spec = FormationSpec(spec.uav_count, spec.wavelength_m, spec.box_m, spec.min_separation_m,
                             args.phase_bits, spec.tolerance_m)
    console = Console()
    total = generations if method is FormationMethod.GA else starts
    label = "GA generations" if method is FormationMethod.GA else "L-BFGS starts"
    with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                  TimeElapsedColumn(), console=console, transient=True) as bar:
        task = bar.add_task(label, total=total)
        result = synthesize(
            spec, sectors, method=method, starts=starts, iterations=iterations, generations=generations,
            population=population, rng=np.random.default_rng(seed), objective=args.objective,
            zenith=args.zenith, progress=lambda done, _total: bar.update(task, completed=done),
        )
    console.print(result_table(scenario.name, spec, sectors, result))
    out = Path(args.out)
    doc = formation_document(scenario, spec, sectors, result, seed=seed, objective=args.objective,
                             zenith=args.zenith)
    atomic_write_text(out / "formation.json", json.dumps(doc, indent=1) + "\n")
    from mavstealth.cli.plots.pattern_plot import pattern_png  # matplotlib only when a plot is drawn

    atomic_write_bytes(out / "pattern.png", pattern_png(spec, result, sectors, title=None))
    console.print(f"wrote {out / 'formation.json'} and {out / 'pattern.png'}")
    return 0


def result_table(name: str, spec: FormationSpec, sectors, result: FormationResult) -> Table:
    """A rich table of the figures of one formation."""
    table = Table(title=f"{name}: {spec.uav_count} UAVs, lambda {spec.wavelength_m * 1e3:.1f} mm, box "
                  f"{' x '.join(f'{b:g}' for b in spec.box_m)} m, min separation {spec.min_separation_m:g} m, "
                  f"{result.method}, {result.seconds:.2f} s")
    table.add_column("figure")
    table.add_column("value", justify="right")
    table.add_row("sector mean |AF|^2/N", f"{result.sector_mean_rel_db:.2f} dB")
    table.add_row("sector mean S (paper)", f"{result.sector_mean_S:.4f}")
    for i, s in enumerate(sectors):
        table.add_row(
            f"  sector {i + 1}: az {math.degrees(s.az_min_rad):g}..{math.degrees(s.az_max_rad):g}, "
            f"el {math.degrees(s.el_min_rad):g}..{math.degrees(s.el_max_rad):g} deg",
            f"mean {result.per_sector_mean_rel_db[i]:.2f} dB, worst {result.per_sector_peak_rel_db[i]:.2f} dB",
        )
    az, el = (math.degrees(a) for a in result.peak_direction)
    table.add_row("peak over the sphere", f"{result.peak_rel_db:.2f} dB at az {az:.1f}, el {el:.1f} deg")
    table.add_row("min 3D separation", f"{result.min_separation_m:.3f} m (>= {spec.min_separation_m:g})")
    table.add_row(f"expected under {spec.tolerance_m * 1e3:.0f} mm ball", f"{result.expected_rel_db:.2f} dB")
    req = result.required_tolerance_m
    table.add_row("tolerance for <= 1 dB loss", "any" if math.isinf(req) else
                  f"{req * 1e3:.1f} mm (lambda/{spec.wavelength_m / req:.0f})")
    table.add_row("objective evaluations", f"{result.evaluations}")
    return table


def formation_document(scenario: Scenario, spec: FormationSpec, sectors, result: FormationResult, *,
                       seed: int, objective: str, zenith: bool = False) -> dict:
    """The ``formation.json`` document (format ``mavstealth-formation`` version 1)."""
    return {
        "format": FORMATION_FORMAT,
        "version": FORMATION_FORMAT_VERSION,
        "scenario": scenario.name,
        "spec": {
            "uav_count": spec.uav_count,
            "wavelength_m": spec.wavelength_m,
            "box_m": list(spec.box_m),
            "min_separation_m": spec.min_separation_m,
            "phase_bits": spec.phase_bits,
            "tolerance_m": spec.tolerance_m,
        },
        "sectors_deg": [
            {"az_min": math.degrees(s.az_min_rad), "az_max": math.degrees(s.az_max_rad),
             "el_min": math.degrees(s.el_min_rad), "el_max": math.degrees(s.el_max_rad)}
            for s in sectors
        ],
        "seed": seed,
        "objective": objective,
        "zenith": zenith,
        "result": result.to_dict(),
    }
