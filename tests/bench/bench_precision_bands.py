"""What positioning precision stealth needs at each radar band (run by hand, prints a table).

    python tests/bench/bench_precision_bands.py [--suppression-db -15] [--loss-db 1]

From the floor of docs/design.md section 3, ``E|AF|^2 = exp(-s_phi^2) |AF_0|^2 + N (1 - exp(-s_phi^2))``,
``s_phi = 2 k s`` (``mavstealth.physics.scattering.expected_power`` / ``los_std_for_loss``), for a
formation planned at ``--suppression-db`` relative to incoherent: the line-of-sight std ``s`` that
keeps the expected suppression within ``--loss-db`` of it (and the ball radius ``a = sqrt(5) s``
it corresponds to), and the expected suppression left by

* the paper's tolerance, a ball of radius lambda/10;
* the int32 deg*1e7 waypoint encoding, budgeted as the missions do: a ball of radius 7.5 mm
  (the worst error relative to the formation, ``missions.build``'s precision budget);
* ArduPilot's whole-centimetre altitudes alone: an error uniform in +-5 mm along the vertical,
  std 10 mm / sqrt(12) = 2.9 mm on a line of sight toward the zenith (times sin(elevation)
  otherwise: negligible for ground radars at grazing elevations).
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from mavstealth.physics.scattering import expected_power, los_std_for_loss, los_std_from_tolerance

C_M_S = 299_792_458.0
BANDS_HZ = (150e6, 450e6, 1e9, 3e9)
ENCODING_BALL_M = 7.5e-3
CM_ALTITUDE_STD_M = 0.01 / math.sqrt(12.0)


def expected_db(rel_ideal: float, los_std_m: float, wavelength_m: float, n: int = 31) -> float:
    """Expected suppression (dB relative to incoherent) of a formation planned at ``rel_ideal``."""
    return float(10 * np.log10(expected_power(rel_ideal * n, n, los_std_m, wavelength_m) / n))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--suppression-db", type=float, default=-15.0)
    ap.add_argument("--loss-db", type=float, default=1.0)
    args = ap.parse_args()
    rel = 10 ** (args.suppression_db / 10)
    print(f"planned {args.suppression_db:g} dB rel. incoherent; s = LOS std keeping the expected value within "
          f"{args.loss_db:g} dB (a = sqrt(5) s, the ball); expected dB under each error")
    print(f"{'band':>8} {'lambda mm':>10} {'lambda/10':>10} {'s mm':>7} {'a mm':>7} "
          f"{'ball l/10':>10} {'int32 7.5mm':>12} {'cm alt':>7} {'int32+cm':>9}")
    for f in BANDS_HZ:
        lam = C_M_S / f
        s_need = float(los_std_for_loss(rel, lam, args.loss_db))
        s_enc = float(los_std_from_tolerance(ENCODING_BALL_M))
        both = math.hypot(s_enc, CM_ALTITUDE_STD_M)
        print(f"{f / 1e6:>5.0f}MHz {1e3 * lam:>10.1f} {1e2 * lam:>10.1f} {1e3 * s_need:>7.2f} "
              f"{1e3 * math.sqrt(5) * s_need:>7.2f} {expected_db(rel, float(los_std_from_tolerance(lam / 10)), lam):>10.1f} "
              f"{expected_db(rel, s_enc, lam):>12.2f} {expected_db(rel, CM_ALTITUDE_STD_M, lam):>7.2f} "
              f"{expected_db(rel, both, lam):>9.2f}")


if __name__ == "__main__":
    main()
