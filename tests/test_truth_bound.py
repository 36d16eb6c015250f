"""The printed flight max Pd bounds the independent truth (issue 21, parts 1 and 2).

Each case is the shipped scenario or a variant generated here (its latitude, swarm size or
frequency changed), planned and built by ``mavstealth run --no-sim`` as a user would; the
vehicles' decoded waypoints (the ``.plan`` files) then go through ``sim.core.truth`` (pymap3d,
4/3-earth refraction, radar horizon; no planner geometry): every held segment over the box of its
true directions and every formation change along its decoded legs. The test fails when the
printed figure (plan.json ``changes.flight_max_pd``, what ``run`` prints as the flight max) is
below the truth / 1.25, or the printed held max below the true held max / 1.25.

The CI cases are small (a few tens of seconds each on the shared 2-core machine, the formation
map cached after the first); the heavy ones (64 UAVs, 3 GHz) are in ``tests/bench/bench_truth.py``
(``--variant n64``), with the figures it printed in docs/missions.md.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from paths import SHIPPED_SCENARIO

sys.path.insert(0, str(Path(__file__).resolve().parent / "bench"))
import bench_truth  # noqa: E402  (the truth tool: sim.core.truth on the decoded waypoints)

TARGET_RATIO = 1.25


def _run(toml: Path, out: Path, *extra: str) -> None:
    done = subprocess.run([sys.executable, "-m", "mavstealth", "run", str(toml), "--out", str(out), "--no-sim",
                           "--no-progress", *extra], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["lat-34", "n12"])
def test_printed_flight_max_bounds_the_truth(variant, tmp_path):
    toml = tmp_path / f"{variant}.toml"
    toml.write_text(bench_truth.variant_scenario(SHIPPED_SCENARIO.read_text(), **bench_truth.VARIANTS[variant]))
    _run(toml, tmp_path / "run")
    scenario, plan, rows, changes = bench_truth.evaluate(tmp_path / "run", "stealth", 0.005, bench_truth.truth.STANDARD_K)
    rec = plan["changes"]
    true_held = max(r["box"] for r in rows)
    true_change = max(c["true"] for c in changes)
    printed_held = rec["held_max_pd"]
    printed = rec["flight_max_pd"]
    assert printed >= max(true_held, true_change) / TARGET_RATIO, (variant, printed, true_held, true_change)
    assert printed_held >= true_held / TARGET_RATIO, (variant, printed_held, true_held)
    for c in changes:  # every change, not only the largest: each printed one bounds its truth
        assert c["plan"] >= c["true"] / TARGET_RATIO or c["true"] <= printed / TARGET_RATIO, (variant, c)
