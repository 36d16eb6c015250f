"""The Pd a real fleet would see: a Monte Carlo of the path's Pd under the measured flight error.

The plan's *expected* figure is the Pd of the expected RCS ``q |AF_0|^2 + N (1 - q)``; a fleet
flies one realization of the error at a time, and a radar sees it once per scan. Here
(issue 21, part 6) the error is drawn as it was measured on ArduCopter SITL (docs/sitl.md:
pairwise relative error p95 16-23 mm in the held segments, correlated over seconds), the swarm
is scanned along its path, and the distribution of the path's max Pd and of the cumulative
detection probability over the scans is reported.

Error model (:class:`FlightErrorModel`). Every UAV's position error, per axis (east, north, up),
is a stationary first-order Gauss-Markov process (Ornstein-Uhlenbeck: the sim's sensor error,
``sim.core.disturbance``), std ``sigma`` and correlation time ``correlation_s``, independent
across UAVs and axes. The difference of two UAVs' errors is then isotropic Gaussian with std
``sqrt(2) sigma`` per axis, its length Maxwell distributed: p95 ``= 2.7955 sqrt(2) sigma``
(``sqrt(chi2_3.ppf(0.95))``), so ``sigma = pair_p95_m / (2.7955 sqrt 2)``: 5.06 mm per axis for
the 20 mm default (the middle of 16-23 mm). The waypoint encoding (int32 deg*1e7 and whole
centimetres) adds per UAV and cell an error uniform over one step per axis, fixed over the cell
(the decoded waypoints), as the planner's error budget carries it (``encoding=True``).

Scans. Each radar scans every ``scan_s`` (default 10 s, a 6 rpm surveillance radar); a cell
is held for its share of the path at the cruise speed (half the steps to its neighbours), so it
is scanned ``max(1, round(dwell / scan_s))`` times, the error process running on across cells.
At each scan every radar that sees the cell takes the cell's worst direction of the ideal
formation over its (padded) sector (the largest ``|AF_0|^2`` on a 64 x 5 az/el grid; the
planner's worst-case convention, so with no error the Monte Carlo gives the planner's ideal
figure up to the grid) at the cell's closest range; the instantaneous RCS ``sigma_e |AF|^2``
is held over the dwell (the error changes over seconds, a dwell lasts milliseconds) and the
scenario's Pd model gives that scan's Pd; radars combine as ``1 - prod(1 - P_r)``. Per draw:
the path max (over cells and scans) and the cumulative ``1 - prod(1 - P)`` over every scan.
Ground-reflected bands are not scanned (the direct sector only).

Pure numpy (no I/O), seeded by the ``numpy.random.Generator`` passed in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from mavstealth.model.plan import PlannedCell
from mavstealth.model.scenario import Scenario
from mavstealth.physics import detection, geodesy, precision, scattering, threat
from mavstealth.physics.threat import ThreatMap

#: p95 of the length of a 3-D standard normal vector (Maxwell): ``sqrt(chi2(3).ppf(0.95))``.
MAXWELL_P95 = 2.7954834829151074
#: Draws of the Monte Carlo and the radars' scan period (s) by default (module docstring).
DEFAULT_DRAWS = 100
DEFAULT_SCAN_S = 10.0
#: The worst direction of a cell's ideal formation toward a radar is taken on this az x el grid.
WORST_GRID = (64, 5)
#: Pd is interpolated on this grid of single-pulse SNR (dB), 0.01 dB apart (Pd moves by < 0.003
#: per 0.01 dB: linear interpolation is good to ~1e-6); under -30 dB Pd is the first value (~Pfa),
#: over +40 dB the last (1).
PD_TABLE_SNR_DB = np.arange(-30.0, 40.0 + 1e-9, 0.01)


@dataclass(frozen=True)
class FlightErrorModel:
    """The flight error as measured on SITL (module docstring): pairwise relative error p95
    ``pair_p95_m``, correlation time ``correlation_s``; ``encoding`` adds the waypoint encoding."""

    pair_p95_m: float = 0.020
    correlation_s: float = 2.0
    encoding: bool = True

    def __post_init__(self):
        if not (math.isfinite(self.pair_p95_m) and self.pair_p95_m >= 0):
            raise ValueError(f"FlightErrorModel.pair_p95_m = {self.pair_p95_m!r}: must be a finite number >= 0")
        if not (math.isfinite(self.correlation_s) and self.correlation_s > 0):
            raise ValueError(f"FlightErrorModel.correlation_s = {self.correlation_s!r}: must be a finite number > 0")

    @property
    def axis_std_m(self) -> float:
        """Each UAV's error std per axis (m): ``pair_p95 / (MAXWELL_P95 sqrt 2)``."""
        return self.pair_p95_m / (MAXWELL_P95 * math.sqrt(2.0))

    def describe(self) -> str:
        return (f"pairwise relative error p95 {1e3 * self.pair_p95_m:g} mm ({1e3 * self.axis_std_m:.2f} mm per axis "
                f"per UAV, Gauss-Markov, correlation {self.correlation_s:g} s)"
                + (" + the waypoint encoding" if self.encoding else ""))


@dataclass(frozen=True)
class FlightErrorPd:
    """The path's Pd under the flight error (module docstring); every Pd in the scenario's model."""

    model: FlightErrorModel
    scan_s: float
    draws: int
    scans: int  # scans of the whole path (sum over its cells)
    path_max_median: float
    path_max_p95: float
    cumulative_median: float
    cumulative_p95: float
    path_max_no_error: float  # the same scans with the ideal formation
    cumulative_no_error: float
    path_max_expected_rcs: float  # the Pd of the expected RCS under this model, max over cells
    cell_max_median: tuple[float, ...]  # per cell: the median over draws of its max over scans
    cell_max_p95: tuple[float, ...]
    path_max_draws: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))  # (draws,)
    cumulative_draws: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))  # (draws,)

    def text(self) -> str:
        """One line, as ``plan`` and ``run`` print it."""
        return (f"Pd under the measured flight error ({self.model.describe()}; every radar scans every "
                f"{self.scan_s:g} s, {self.scans} scans of the path, {self.draws} draws): path max median "
                f"{self.path_max_median:.4g}, p95 {self.path_max_p95:.4g}; cumulative over the scans median "
                f"{self.cumulative_median:.4g}, p95 {self.cumulative_p95:.4g}; beside: the expected RCS "
                f"{self.path_max_expected_rcs:.4g}, no error {self.path_max_no_error:.4g} "
                f"(cumulative {self.cumulative_no_error:.4g}); held cells, worst direction per scan")

    def to_dict(self) -> dict:
        return {"pair_p95_m": self.model.pair_p95_m, "correlation_s": self.model.correlation_s,
                "encoding": self.model.encoding, "scan_s": self.scan_s, "draws": self.draws, "scans": self.scans,
                "path_max_median": self.path_max_median, "path_max_p95": self.path_max_p95,
                "cumulative_median": self.cumulative_median, "cumulative_p95": self.cumulative_p95,
                "path_max_no_error": self.path_max_no_error, "cumulative_no_error": self.cumulative_no_error,
                "path_max_expected_rcs": self.path_max_expected_rcs}


def dwell_s(centers_m: np.ndarray, speed_m_s: float) -> np.ndarray:
    """Seconds each path cell is held: half the steps to its neighbours at ``speed_m_s``."""
    c = np.asarray(centers_m, dtype=float)
    steps = np.hypot(*np.diff(c, axis=0).T) if len(c) > 1 else np.zeros(0)
    share = np.zeros(len(c))
    share[:-1] += 0.5 * steps
    share[1:] += 0.5 * steps
    if len(c) == 1:
        share[0] = 0.0
    return share / speed_m_s


def worst_directions(offsets_m: np.ndarray, phase_bits: np.ndarray, spans: ThreatMap, wavelength_m: float,
                     grid: tuple[int, int] = WORST_GRID) -> np.ndarray:
    """Unit vectors (P, R, 3): per cell and radar the direction of the largest ideal ``|AF|^2``
    on an az x el grid over the (padded) direct sector (nan where the radar does not see the cell)."""
    p_cells, n_radars = spans.shape
    out = np.full((p_cells, n_radars, 3), np.nan)
    u = np.linspace(0.0, 1.0, grid[0])
    v = np.linspace(0.0, 1.0, grid[1])
    for p in range(p_cells):
        for r in np.flatnonzero(spans.visible[p]):
            az = spans.az_min_rad[p, r] + u * (spans.az_max_rad[p, r] - spans.az_min_rad[p, r])
            el = spans.el_min_rad[p, r] + v * (spans.el_max_rad[p, r] - spans.el_min_rad[p, r])
            dirs = scattering.directions(*np.meshgrid(az, el, indexing="ij")).reshape(-1, 3)
            power = np.abs(scattering.array_factor(offsets_m[p], dirs, wavelength_m, phase_bits[p])) ** 2
            out[p, r] = dirs[int(np.argmax(power))]
    return out


def relative_power(offsets_m: np.ndarray, phase_bits: np.ndarray, direction: np.ndarray, errors_m: np.ndarray,
                   wavelength_m: float) -> np.ndarray:
    """``|AF|^2 / N`` (...) toward the unit vector ``direction`` of the formation ``offsets_m``
    (N, 3) with phase bits (N,), each UAV displaced by ``errors_m`` (..., N, 3) (eqs. 3 and 5,
    two-way phase ``2k (r_n + e_n) . u``); only the errors along the line of sight matter."""
    d = np.asarray(direction, dtype=float)
    k2 = 4.0 * math.pi / wavelength_m
    signs = 1.0 - 2.0 * np.asarray(phase_bits, dtype=float)
    e_los = np.asarray(errors_m) @ d.astype(np.asarray(errors_m).dtype)
    phase = k2 * (np.asarray(offsets_m, dtype=float) @ d + e_los.astype(float))
    re = (np.cos(phase) * signs).sum(axis=-1)
    im = (np.sin(phase) * signs).sum(axis=-1)
    return (re * re + im * im) / len(signs)


def cell_spans(scenario: Scenario, cells: Sequence[PlannedCell]) -> ThreatMap:
    """The threat spans (padded) of a plan's cells, one row each, on the scenario's grid."""
    reg = scenario.region
    c = reg.cell_size_km
    x0 = np.array([cell.ix for cell in cells]) * c
    y0 = np.array([cell.iy for cell in cells]) * c
    return threat.scenario_spans(scenario, x0, np.minimum(x0 + c, reg.width_km), y0, np.minimum(y0 + c, reg.height_km))


def path_pd_under_error(scenario: Scenario, cells: Sequence[PlannedCell], model: FlightErrorModel = FlightErrorModel(),
                        *, rng: np.random.Generator, draws: int = DEFAULT_DRAWS, scan_s: float = DEFAULT_SCAN_S,
                        spans: ThreatMap | None = None) -> FlightErrorPd:
    """The Monte Carlo of the module docstring for a plan's ``cells`` (path order); ``spans``: their
    threat spans, one row each (default :func:`cell_spans`)."""
    spans = cell_spans(scenario, cells) if spans is None else spans
    if draws < 2:
        raise ValueError(f"draws = {draws!r}: must be >= 2")
    if not (math.isfinite(scan_s) and scan_s > 0):
        raise ValueError(f"scan_s = {scan_s!r}: must be a finite number > 0")
    if spans.shape[0] != len(cells):
        raise ValueError(f"spans has {spans.shape[0]} rows for {len(cells)} cells")
    sw = scenario.swarm
    lam, n = sw.wavelength_m, sw.uav_count
    offsets = np.array([c.offsets_m for c in cells])
    bits = np.array([c.phase_bits for c in cells])
    worst = worst_directions(offsets, bits, spans, lam)
    dwell = dwell_s(np.array([c.center_m for c in cells]), sw.cruise_speed_m_s)
    n_scans = np.maximum(1, np.rint(dwell / scan_s)).astype(int)
    sigma = model.axis_std_m
    phi = math.exp(-scan_s / model.correlation_s)
    step = np.zeros(3)
    if model.encoding:
        dn, de = geodesy.deg_e7_step_m(scenario.origin.lat_deg)
        step = np.array([de, dn, precision.ALTITUDE_STEP_M])
    det = scenario.detection
    rcs_n = n * sw.uav_rcs_m2
    tables = {}  # per (Pfa, pulses): Pd on a 0.01 dB SNR grid (interpolated)

    def pd_of(r: int, rng_m: float, rel: np.ndarray) -> np.ndarray:
        radar = scenario.radars[r]
        key = (radar.pfa, radar.pulses)
        if key not in tables:
            tables[key] = detection.pd_model(10 ** (PD_TABLE_SNR_DB / 10), radar.pfa, radar.pulses, det.model,
                                             det.albersheim_low_snr)
        snr_db = 10 * np.log10(np.maximum(detection.snr(radar, lam, rng_m, rcs_n * np.asarray(rel)), 1e-30))
        return np.interp(snr_db, PD_TABLE_SNR_DB, tables[key])

    state = (sigma * rng.standard_normal(size=(draws, n, 3))).astype(np.float32)  # stationary from the first scan
    gain = sigma * math.sqrt(1.0 - phi * phi)
    log_miss = np.zeros(draws)  # sum over scans of log(1 - P)
    path_max = np.zeros(draws)
    cell_med, cell_p95 = [], []
    max0 = log_miss0 = 0.0
    max_expected = 0.0
    for p in range(len(cells)):
        s = int(n_scans[p])
        # the error at this cell's scans (draws, s, N, 3), the process running on from the last cell:
        # e_i = phi e_(i-1) + sigma sqrt(1 - phi^2) xi_i
        xi = rng.standard_normal(size=(draws, s, n, 3), dtype=np.float32)  # float32: mm-scale errors
        errs = np.empty_like(xi)
        acc = state
        for i in range(s):  # s ~ 30 steps per cell
            acc = np.float32(phi) * acc + np.float32(gain) * xi[:, i]
            errs[:, i] = acc
        state = acc
        if model.encoding:
            errs += (rng.uniform(-0.5, 0.5, size=(draws, 1, n, 3)) * step).astype(np.float32)
        pd_scan = np.zeros((draws, s))  # combined over radars
        pd0 = pd_exp = 0.0
        for r in np.flatnonzero(spans.visible[p]):
            d = worst[p, r]
            rng_m = float(spans.range_min_m[p, r])
            rel = relative_power(offsets[p], bits[p], d, errs, lam)  # (draws, s)
            rel0 = float(relative_power(offsets[p], bits[p], d, np.zeros((1, n, 3)), lam)[0])
            los = math.sqrt(sigma ** 2 + float(np.sum((step * d) ** 2)) / 12.0)
            rel_e = float(scattering.expected_power(rel0 * n, n, los, lam)) / n
            pd_r = pd_of(int(r), rng_m, rel)
            p0, pe = (float(pd_of(int(r), rng_m, np.array(x))) for x in (rel0, rel_e))
            pd_scan = 1.0 - (1.0 - pd_scan) * (1.0 - pd_r)
            pd0 = 1.0 - (1.0 - pd0) * (1.0 - p0)
            pd_exp = 1.0 - (1.0 - pd_exp) * (1.0 - pe)
        cell_max = pd_scan.max(axis=1)
        path_max = np.maximum(path_max, cell_max)
        log_miss += np.log1p(-np.clip(pd_scan, 0.0, 1.0 - 1e-16)).sum(axis=1)
        cell_med.append(float(np.median(cell_max)))
        cell_p95.append(float(np.percentile(cell_max, 95)))
        max0 = max(max0, pd0)
        log_miss0 += s * math.log1p(-min(pd0, 1.0 - 1e-16))
        max_expected = max(max_expected, pd_exp)
    cumulative = -np.expm1(log_miss)
    return FlightErrorPd(
        model=model, scan_s=scan_s, draws=draws, scans=int(n_scans.sum()),
        path_max_median=float(np.median(path_max)), path_max_p95=float(np.percentile(path_max, 95)),
        cumulative_median=float(np.median(cumulative)), cumulative_p95=float(np.percentile(cumulative, 95)),
        path_max_no_error=float(max0), cumulative_no_error=float(-math.expm1(log_miss0)),
        path_max_expected_rcs=float(max_expected),
        cell_max_median=tuple(cell_med), cell_max_p95=tuple(cell_p95),
        path_max_draws=path_max, cumulative_draws=cumulative,
    )
