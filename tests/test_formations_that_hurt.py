"""Formations that hurt (issue 21 part 3): where every formation the map has for a cell is seen
more than the incoherent swarm, the cell is costed as the incoherent swarm, and the plan says
where and why.

Generated cases: the small 40 km scenario of test_planner at 1 GHz and at 3 GHz (radars close to
the path, so wide threat sectors where no formation beats ``N sigma_e``).
"""

import re

import numpy as np
import pytest
from scipy import stats

from mavstealth.model.figures import fallback_text
from mavstealth.io.scenario_file import parse_scenario_toml
from mavstealth.planning.cost_map import FALLBACK_MIN_PD_EXCESS, CellStatus
from mavstealth.planning.dijkstra import shortest_path
from mavstealth.planning.planner import cost_graph, plan_scenario
from test_planner import FAST, RADAR, SMALL


def _scenario(freq_hz: float):
    text = SMALL.replace("freq_hz = 1.0e9", f"freq_hz = {freq_hz:.6g}")
    text += "".join(RADAR.format(name=f"R{i + 1}", x=x, y=y) for i, (x, y) in enumerate(((14.0, 24.0), (26.0, 13.0))))
    return parse_scenario_toml(text, source=f"hurt-{freq_hz:g}.toml")


@pytest.fixture(scope="module", params=[1e9, 3e9], ids=["1GHz", "3GHz"])
def case(request):
    s = _scenario(request.param)
    return s, plan_scenario(s, settings=FAST)


def test_no_cell_is_costed_above_the_incoherent_swarm(case):
    s, out = case
    cm = out.cell_map
    planned = cm.combined("expected")
    incoherent = cm.combined("baseline")
    fell = np.isfinite(cm.fallback_pd)
    assert (cm.status[fell] != CellStatus.INCOHERENT_BETTER).sum() == (cm.status[fell] == CellStatus.PRUNED).sum()
    assert fell.sum() >= 3, "the generated case must have formations that hurt"
    # the replaced formations were seen more than the incoherent swarm there, by the margin ...
    assert np.all(cm.fallback_pd[fell] > incoherent[fell] + FALLBACK_MIN_PD_EXCESS)
    assert np.all(np.nanmax(cm.fallback_peak_db[fell], axis=1) > 0.0)  # some radar sees it over N sigma_e
    assert not np.any(cm.status[~fell] == CellStatus.INCOHERENT_BETTER)
    # ... and now no cell of the map is costed above the incoherent swarm by more than it
    assert np.all(planned <= incoherent + FALLBACK_MIN_PD_EXCESS)
    # the fallback cells keep their formation and its figures (no fixed layout flies the incoherent figure)
    assert np.array_equal(cm.fallback_peak_db[fell], cm.peak_rel_db[fell], equal_nan=True)
    # Pd of N sigma_e at the closest range: eq. (6) and Marcum's Q1 (one pulse, non-fluctuating),
    # written out here: SNR = P G^2 lambda^2 sigma / ((4 pi)^3 k T B F L R^4), Pd = Q1(sqrt(2 SNR), sqrt(-2 ln Pfa))
    sw = s.swarm
    for c in np.flatnonzero(fell)[:5]:
        for r in np.flatnonzero(out.threat.visible[c]):
            rd = s.radars[r]
            assert rd.pulses == 1 and s.detection.model.value == "marcum"
            den = ((4 * np.pi) ** 3 * 1.380649e-23 * rd.noise_temp_k * rd.bandwidth_hz
                   * 10 ** (rd.noise_figure_db / 10) * 10 ** (rd.losses_db / 10) * out.threat.range_min_m[c, r] ** 4)
            snr = rd.tx_power_w * 10 ** (rd.gain_db / 5) * sw.wavelength_m ** 2 * sw.uav_count * sw.uav_rcs_m2 / den
            pd = float(stats.ncx2.sf(-2 * np.log(rd.pfa), 2, 2 * snr))
            assert cm.pd_expected[c, r] == pytest.approx(pd, rel=1e-9, abs=1e-15)


def test_the_plan_says_where_and_why(case):
    s, out = case
    plan = out.stealth
    fell = [(k, c) for k, c in enumerate(plan.cells) if c.fallback]
    nodes = [out.grid.node(c.ix, c.iy) for _, c in fell]
    assert all(out.cell_map.status[n] == CellStatus.INCOHERENT_BETTER for n in nodes)
    assert plan.metrics.cell_status_on_path["incoherent_better"] == len(fell)
    for (k, c), n in zip(fell, nodes):
        # the cell's Pd are the incoherent swarm's, its formation's peak the map's; its reason names
        # the worst radar and both Pd
        assert c.pd_stealth_expected == c.pd_baseline == c.pd_stealth
        assert c.peak_suppression_db == pytest.approx(float(np.nanmax(out.cell_map.peak_rel_db[n])), abs=0)
        peak = out.cell_map.fallback_peak_db[n]
        r = int(np.nanargmax(peak))
        m = re.fullmatch(r"the formation is seen \+(\d+\.\d) dB over the incoherent swarm toward (R\d) "
                         r"\(Pd (\S+) expected against (\S+) incoherent\): costed as the incoherent swarm", c.fallback)
        assert m, c.fallback
        assert (float(m[1]), m[2]) == (round(float(peak[r]), 1), s.radars[r].name)
        assert float(m[3]) > float(m[4])
    text = fallback_text(plan)
    if fell:
        assert text.splitlines()[0].startswith(f"formations that hurt: {len(fell)} of {len(plan.cells)} cells")
        assert len(text.splitlines()) == len(fell) + 1
    else:
        assert text == ""
    # none of the stealth path's cells is costed above the incoherent swarm on the same path
    assert all(c.pd_stealth_expected <= c.pd_baseline + FALLBACK_MIN_PD_EXCESS for c in plan.cells)


def test_the_pruned_map_keeps_its_optimality_certificate(case):
    """The lazy pruning searches with the fallback applied: with every never-synthesized cell at
    Pd 0 (pruned, whether or not it then fell back) the optimum does not improve."""
    s, out = case
    cm = out.cell_map
    pd = cm.combined("expected")
    pruned = cm.status == CellStatus.PRUNED
    assert (pruned & np.isfinite(cm.fallback_pd)).any(), "the case must have pruned cells that fall back"
    opt = shortest_path(cost_graph(s, out.grid, pd))
    bound = shortest_path(cost_graph(s, out.grid, np.where(pruned, 0.0, pd)))
    assert bound.cost == pytest.approx(opt.cost, rel=1e-12)
    assert not pruned[opt.path].any()
