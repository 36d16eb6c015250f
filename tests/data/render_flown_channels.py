"""A matplotlib rendering of what docs/foxglove-layout.json shows, for docs/ (NOT a Foxglove screenshot).

No Foxglove or Lichtblick viewer could be run here (docs/flown.md says why), so this draws the
same ``/flown/*`` messages the layout's panels draw (Map, 3D top view, the two Plots, the Log),
from the recorded SITL flight replayed through the stream the recorder and every live server
publish (tests/live_helpers.replay_flown), and says on the figure that it is matplotlib::

    python tests/data/render_flown_channels.py docs/flown-channels-matplotlib.png \\
        [--flight tests/data/sitl_timekeeping_3uav.mcap --plan tests/data/sitl_timekeeping_plan.tar.xz]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))


def main(argv=None) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from live_helpers import replay_flown

    import io

    from mavstealth.io.atomic import atomic_write_bytes
    from mavstealth.runlog import schemas as rs

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out", type=Path, help="PNG to write")
    p.add_argument("--flight", type=Path, default=HERE / "sitl_timekeeping_3uav.mcap")
    p.add_argument("--plan", type=Path, default=HERE / "sitl_timekeeping_plan.tar.xz")
    a = p.parse_args(argv)
    for name, path in (("--flight", a.flight), ("--plan", a.plan)):
        if not path.is_file():
            p.error(f"{name} {path}: no such file")
    with tempfile.TemporaryDirectory() as d:
        _advertised, messages = replay_flown(a.flight, a.plan, Path(d))
    t0 = messages[0][0]
    by: dict[str, list] = {}
    for t, topic, m in messages:
        by.setdefault(topic, []).append(((t - t0) * 1e-9, m))

    fig = plt.figure(figsize=(14, 8.5), constrained_layout=True)
    grid = fig.add_gridspec(3, 2, width_ratios=[1.1, 1])
    fig.suptitle("matplotlib rendering of the /flown/* channels that docs/foxglove-layout.json shows - "
                 "NOT a Foxglove screenshot\nrecorded ArduCopter SITL flight, 3 vehicles with the "
                 f"time-keeping ({a.flight.name}), replayed through the recorder's and live view's stream",
                 fontsize=11)
    ax = fig.add_subplot(grid[0:2, 0])
    for topic in sorted(t for t in by if t.startswith(rs.FLOWN_FIX_PREFIX)):
        fixes = [m for _t, m in by[topic]]
        ax.plot([f["longitude"] for f in fixes], [f["latitude"] for f in fixes], lw=1,
                label=topic)
    ax.set(title="Map panel: /flown/fix/<vehicle> (foxglove.LocationFix)", xlabel="longitude (deg)",
           ylabel="latitude (deg)")
    ax.legend(fontsize=8)
    ax.ticklabel_format(useOffset=False)
    held = by.get(rs.FLOWN_FORMATION, [])
    ax = fig.add_subplot(grid[2, 0])
    if held:  # the scene at the last held-window formation message
        t_last = held[-1][0]
        scene = min(by[rs.FLOWN_SWARM], key=lambda tm: abs(tm[0] - t_last))[1]
        ent = scene["entities"][0]
        xs = [s["pose"]["position"]["x"] for s in ent["spheres"]]
        ys = [s["pose"]["position"]["y"] for s in ent["spheres"]]
        ax.scatter(xs, ys, s=120)
        for x, y, txt in zip(xs, ys, ent["texts"]):
            ax.annotate(txt["text"], (x, y), textcoords="offset points", xytext=(6, 6), fontsize=8)
        ax.set(title=f"3D panel (top view): /flown/swarm in frame 'swarm' at t = {t_last:.0f} s",
               xlabel="east of the centroid (m)", ylabel="north (m)")
        ax.set_aspect("equal", adjustable="datalim")
    ax = fig.add_subplot(grid[0, 1])
    ts = [t for t, _m in held]
    for key, label in (("max_m", "max per vehicle"), ("worst_pair_m", "worst pair"),
                       ("tolerance_m", "tolerance (lambda/10)")):
        ax.plot(ts, [m[key] for _t, m in held], ".", ms=3, label=label)
    ax.set_yscale("log")
    ax.text(0.01, 0.02, "the live picture on receive times (SITL x5: 1 ms of link jitter is 75 mm);\n"
            "the measurement is `review --plan` / `check --flown` (docs/flown.md)", transform=ax.transAxes,
            fontsize=7.5, va="bottom")
    ax.set(title="Plot panel: /flown/formation (held windows)", xlabel="t (s, receive time)", ylabel="m")
    ax.legend(fontsize=8)
    ax = fig.add_subplot(grid[1, 1])
    sep = by.get(rs.FLOWN_SEPARATION, [])
    ax.plot([t for t, _m in sep], [m["min_m"] for _t, m in sep], lw=1, label="closest pair")
    ax.plot([t for t, _m in sep], [m["required_m"] for _t, m in sep], lw=1, label="required")
    ax.set(title="Plot panel: /flown/separation", xlabel="t (s, receive time)", ylabel="m", ylim=(0, None))
    ax.legend(fontsize=8)
    ax = fig.add_subplot(grid[2, 1])
    ax.axis("off")
    alerts = [f"{t:7.1f} s  {m['message']}" for t, m in by.get(rs.FLOWN_LOG, [])]
    behind = f"furthest behind (last): {held[-1][1]['behind']}" if held else ""
    ax.set_title("Log panel: /flown/log (foxglove.Log)   |   Raw Messages: /flown/formation.behind", fontsize=10)
    ax.text(0, 1, "\n".join(alerts[:12] + ([f"... {len(alerts) - 12} more"] if len(alerts) > 12 else [])
                            + ["", behind]), va="top", family="monospace", fontsize=7.5)
    buf = io.BytesIO()
    fig.savefig(buf, dpi=90, format="png")
    atomic_write_bytes(a.out, buf.getvalue())
    print(f"wrote {a.out}: {len(by.get(rs.FLOWN_FORMATION, []))} formation, {len(sep)} separation, "
          f"{len(alerts)} alert messages")
    return 0


if __name__ == "__main__":
    sys.exit(main())
