"""``check``'s off-nominal part: failure injection (``--lag``, ``--skew``, ``--fail``) and the abort
sweep (``--abort-sweep``): parsing the options, running them, printing what happened."""

from __future__ import annotations

import argparse
import math
import re

import numpy as np
from rich.console import Console
from rich.table import Table

from mavstealth.model.errors import MissionFileError

SWEEP_HZ = 10.0  # the sweep and the injection report read the flight at this rate
_UAV = r"uav-(\d{1,3})"


def add_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("off-nominal (docs/sim.md)")
    g.add_argument("--lag", metavar="UAV@T:S", action="append", default=[],
                   help="UAV falls S seconds behind at mission time T (its mission held for S s), e.g. uav-07@3600:2.0")
    g.add_argument("--skew", metavar="UAV:S", action="append", default=[],
                   help="UAV's mission starts S seconds after the others', e.g. uav-03:0.5")
    g.add_argument("--fail", metavar="UAV@T:KIND", action="append", default=[],
                   help="UAV fails at time T: stop (hovers), rtl, land, gps (drifts, then its escape) or link "
                   "(continues: the link failsafe), e.g. uav-07@1200:gps")
    g.add_argument("--no-escape", action="store_true",
                   help="a lag or skew past the UAV's margin does not trigger its planned escape (shows what the "
                   "margin protects against)")
    g.add_argument("--abort-sweep", action="store_true",
                   help="fly the abort plan (DIR/missions/abort.json) from random moments and every formation "
                   "change: the swarm abort and every UAV's single escape; exit 1 on a pair under the minimum")
    g.add_argument("--abort-moments", type=int, default=100, metavar="N",
                   help="random moments of the sweep (default 100, at least 1)")


def _uav(text: str, spec: str, n: int) -> int:
    k = int(text)
    if not 1 <= k <= n:
        raise MissionFileError(f"{spec}: uav-{text}: the missions have uav-01 ... uav-{n:02d}")
    return k - 1


def _float(text: str, spec: str, what: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise MissionFileError(f"{spec}: {what} {text!r} is not a number") from None
    if not math.isfinite(x) or x < 0:
        raise MissionFileError(f"{spec}: {what} {text!r} must be finite and >= 0")
    return x


def injections_from_args(args: argparse.Namespace, n: int):
    """The :class:`sim.core.injection.Injection` list of ``--lag``/``--skew``/``--fail``."""
    from sim.core.injection import FailKind, Injection

    out = []
    for spec in args.lag:
        m = re.fullmatch(_UAV + r"@([^:]+):(.+)", spec.strip())
        if not m:
            raise MissionFileError(f"--lag {spec!r}: expected UAV@T:S, e.g. uav-07@3600:2.0")
        out.append((f"--lag {spec}", FailKind.LAG, _uav(m[1], f"--lag {spec}", n), _float(m[2], f"--lag {spec}", "T"),
                    _float(m[3], f"--lag {spec}", "S")))
    for spec in args.skew:
        m = re.fullmatch(_UAV + r":(.+)", spec.strip())
        if not m:
            raise MissionFileError(f"--skew {spec!r}: expected UAV:S, e.g. uav-03:0.5")
        out.append((f"--skew {spec}", FailKind.SKEW, _uav(m[1], f"--skew {spec}", n), 0.0,
                    _float(m[2], f"--skew {spec}", "S")))
    kinds = [k.value for k in FailKind if k not in (FailKind.LAG, FailKind.SKEW)]
    for spec in args.fail:
        m = re.fullmatch(_UAV + r"@([^:]+):(\w+)", spec.strip())
        if not m or m[3] not in kinds:
            raise MissionFileError(f"--fail {spec!r}: expected UAV@T:KIND with KIND one of {', '.join(kinds)}, "
                                   "e.g. uav-07@1200:gps")
        out.append((f"--fail {spec}", FailKind(m[3]), _uav(m[1], f"--fail {spec}", n), _float(m[2], f"--fail {spec}", "T"),
                    0.0))
    result = []
    for spec, kind, uav, t, value in out:
        try:
            result.append(Injection(kind, uav, t, value))
        except ValueError as exc:
            raise MissionFileError(f"{spec}: {exc}") from None
    if args.abort_moments < 1:
        raise MissionFileError(f"--abort-moments = {args.abort_moments}: must be >= 1")
    return result


def read_abort(directory, needed: bool):
    """The plan directory's abort plan (None when absent and not ``needed``)."""
    from mavstealth.io.abort_files import ABORT_FILE_NAME, read_abort_plan

    path = directory / "missions" / ABORT_FILE_NAME
    if not path.is_file():
        if needed:
            raise MissionFileError(f"{path}: no abort plan (written by `mavstealth missions` / `plan` / `run`): "
                                   "--abort-sweep and --fail gps need it")
        return None
    return read_abort_plan(path)


def print_injection(console: Console, injections, report, recorder, monitor, scenario, missions, enu_to_geodetic,
                    escape: bool, abort) -> dict:
    """What the injected vehicles and the others did: pair minima among those still flying, and the
    stealth with each failed vehicle gone. Returns the JSON figures."""
    from sim.core.injection import FailKind, pair_minima, stealth_without

    t, p = recorder.t_s, recorder.positions_m
    home_h = [m.home_alt_m for m in missions]
    d_min = scenario.swarm.min_separation_m
    out = []
    for inj in injections:
        after = inj.t_s if inj.kind is not FailKind.SKEW else 0.0
        pm = pair_minima(t, p, after, home_h, enu_to_geodetic)
        i = inj.uav
        mine = pm[i]
        others = np.delete(np.delete(pm, i, axis=0), i, axis=1)
        j = int(np.argmin(mine))
        bound = abort.bound_s[i] if abort is not None and abort.bound_s else math.inf
        if inj.kind in (FailKind.LAG, FailKind.SKEW):
            left = escape and abort is not None and inj.value_s > bound
            reaction = (f"past its margin {1e3 * bound:.0f} ms: leaves by its planned escape" if left else
                        f"{'within' if inj.value_s <= bound else 'past'} its margin {1e3 * bound:.0f} ms: flies on "
                        f"{inj.value_s:g} s late" + ("" if inj.value_s <= bound else " (escape off)"))
        else:
            reaction = {FailKind.STOP: "hovers where it stopped", FailKind.LAND: "lands where it is",
                        FailKind.RTL: "flies ArduCopter's RTL (climb to RTL_ALT, straight home, land)",
                        FailKind.GPS: "drifts, then its EKF/GPS failsafe: its planned escape",
                        FailKind.LINK: "link failsafe 'continue': flies its mission on"}[inj.kind]
        gone = stealth_without(monitor, scenario, t, p, enu_to_geodetic, i)
        cells = [c for c, (t0, t1) in enumerate(monitor.windows) if t1 is not None and t1 > after]
        with_all = [report.cells[c].pd_achieved_max for c in cells]
        without = [gone[c] for c in cells]
        console.print(f"[bold]{inj.describe()}[/bold]: {reaction}; the others fly their missions on")
        console.print(f"  closest to it while both fly (from t = {after:g} s): {mine[j]:.3f} m (uav-{j + 1:02d})"
                      + ("" if mine[j] >= d_min else f" [red]< {d_min:g} m[/red]")
                      + f"; closest pair among the others: {others.min():.3f} m")
        if cells:
            table = Table(title=f"stealth with {inj.name} gone (cells held after t = {after:g} s)")
            for col in ("cell", "Pd flown max (all)", f"Pd max without {inj.name}"):
                table.add_column(col, justify="right")
            for c, a, b in list(zip(cells, with_all, without))[:20]:
                table.add_row(str(c), f"{a:.4f}" if np.isfinite(a) else "-", f"{b:.4f}" if np.isfinite(b) else "-")
            console.print(table)
        out.append({"injection": inj.describe(), "kind": inj.kind.value, "uav": i, "t_s": inj.t_s,
                    "value_s": inj.value_s, "reaction": reaction, "closest_to_it_m": float(mine[j]),
                    "closest_to_it_uav": j, "closest_others_m": float(others.min()) if others.size else None,
                    "pair_min_m": [[None if not np.isfinite(x) else float(x) for x in row] for row in pm],
                    "pd_without": {str(c): (None if not np.isfinite(b) else b) for c, b in zip(cells, without)}})
    return {"injections": out}


def print_sweep(console: Console, sweep) -> dict:
    """The abort sweep's figures; the violations named by their moment."""
    d = sweep.min_separation_m
    sw, si = sweep.worst(sweep.swarm), sweep.worst(sweep.single)
    console.print(f"[bold]abort sweep[/bold]: {len(sweep.swarm)} moments ({sum(o.label == 'random' for o in sweep.swarm)} "
                  f"random, the rest at formation changes)")
    if sw is not None:
        console.print(f"  swarm abort (all at once): min separation {sw.min_m:.3f} m at t = {sw.t_s:.1f} s "
                      f"({sw.label}, {sw.phase}, uav-{sw.pair[0] + 1:02d}/uav-{sw.pair[1] + 1:02d}); per phase worst: "
                      + ", ".join(f"{k} {min(o.phases[k] for o in sweep.swarm):.2f} m" for k in sw.phases))
    if si is not None:
        console.print(f"  single escape (one UAV, the others fly on): {len(sweep.single)} escapes, min separation "
                      f"{si.min_m:.3f} m (uav-{si.uav + 1:02d} at t = {si.t_s:.1f} s, {si.label}, {si.phase}); "
                      f"{sweep.blocked} blocked exits flown as the swarm abort")
    bad = sweep.violations
    if bad:
        console.print(f"[red]{len(bad)} aborts under {d:g} m[/red] (first 15):")
        for o in bad[:15]:
            who = "swarm abort" if o.uav < 0 else f"uav-{o.uav + 1:02d} escaping"
            console.print(f"  t = {o.t_s:9.2f} s ({o.label}): {who}: {o.min_m:.3f} m in {o.phase}")
    console.print(f"[bold]{'PASS' if sweep.ok else 'FAIL'}[/bold]: abort sweep")

    def row(o):
        return {"t_s": o.t_s, "label": o.label, "uav": o.uav, "min_m": o.min_m, "pair": list(o.pair), "phase": o.phase,
                "phases": {k: (v if np.isfinite(v) else None) for k, v in o.phases.items()}}

    return {"abort_sweep": {"ok": sweep.ok, "moments": len(sweep.swarm), "blocked": sweep.blocked,
                            "swarm": [row(o) for o in sweep.swarm],
                            "single_worst": row(si) if si is not None else None,
                            "violations": [row(o) for o in bad]}}
