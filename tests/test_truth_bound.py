"""The printed flight max Pd bounds the independent truth (issue 21, parts 1 and 2).

Each case is the shipped scenario or a variant generated here (its latitude, swarm size or
frequency changed), planned and built by ``mavstealth run --no-sim`` as a user would; the
vehicles' decoded waypoints (the ``.plan`` files) then go through ``sim.core.truth`` (pymap3d,
4/3-earth refraction, radar horizon; no planner geometry): every held segment over the box of its
true directions and every formation change along its decoded legs. The test fails when the
printed figure (plan.json ``changes.flight_max_pd``, what ``run`` prints as the flight max) is
below the truth / 1.25, or the printed held max below the true held max / 1.25.

The CI case is the one that failed (3 GHz, about 45 s with a cold formation-map cache on the
shared 2-core machine); the others (62 N, 34 S, 12 and 64 UAVs, 150 MHz) run in
``tests/bench/bench_truth.py``, with the figures it printed in docs/missions.md.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from paths import SHIPPED_SCENARIO

sys.path.insert(0, str(Path(__file__).resolve().parent / "bench"))
import bench_truth  # noqa: E402  (the truth tool: sim.core.truth on the decoded waypoints)

TARGET_RATIO = 1.25


def _run(toml: Path, out: Path, *extra: str, env: dict[str, str] | None = None) -> None:
    done = subprocess.run([sys.executable, "-m", "mavstealth", "run", str(toml), "--out", str(out), "--no-sim",
                           "--no-progress", *extra], capture_output=True, text=True, timeout=600, env=env)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]


@pytest.mark.slow
def test_printed_flight_max_bounds_the_truth_at_3_ghz(tmp_path):
    """3 GHz (the 31-UAV shipped scenario, precision relaxed to 20 mm as the issue ran it): the case
    whose planned cells' own figures fell below the truth (held 0.00101 printed, 0.00466 true;
    changes 0.00065 printed, 0.0027 true, before the held segments and the changes were priced with
    the decoded waypoints)."""
    variant = "f3GHz"
    toml = tmp_path / f"{variant}.toml"
    toml.write_text(bench_truth.variant_scenario(SHIPPED_SCENARIO.read_text(), **bench_truth.VARIANTS[variant]))
    env = os.environ | {"XDG_CACHE_HOME": str(tmp_path / "cache")}  # cold: the figures of a first run
    _run(toml, tmp_path / "run", "--allow-precision-m", str(bench_truth.ALLOW_PRECISION_M[variant]), env=env)
    scenario, plan, rows, changes = bench_truth.evaluate(tmp_path / "run", "stealth", 0.005, bench_truth.truth.STANDARD_K)
    rec = plan["changes"]
    true_held = max(r["box"] for r in rows)
    true_change = max(c["true"] for c in changes)
    planned_cells = max(c["pd_stealth_expected"] for c in plan["cells"])
    # the test can fail: the cells' figures as planned (the decoded waypoints not priced) do not bound it
    assert planned_cells < true_held / TARGET_RATIO, (planned_cells, true_held)
    assert rec["flight_max_pd"] >= max(true_held, true_change) / TARGET_RATIO, (rec, true_held, true_change)
    assert rec["held_max_pd"] >= true_held / TARGET_RATIO, (rec["held_max_pd"], true_held)
    for r in rows:  # each held segment's printed figure bounds its own truth
        assert r["printed"] >= r["box"] / TARGET_RATIO, r
    for c in changes:  # each change's printed figure bounds its own truth
        assert c["plan"] >= c["true"] / TARGET_RATIO, c
