"""CLI subcommands: one module per command, named after it, defining ``register(subparsers)``.

``register`` adds its parser (with ``help=COMMANDS[name]``) and sets ``func(args) -> int`` (the
exit status) as default. :data:`COMMANDS` lists every command with its one-line help, in the
order of ``mavstealth --help``: the top-level help is printed from it without importing any
command, and only the command that runs is imported (``mavstealth.cli.main``).
"""

COMMANDS: dict[str, str] = {
    "run": "the main job: plan, write missions, fly and check them in the sim, optionally upload; "
           "log to DIR/run.mcap",
    "detect": "print Pd against range for each radar and the swarm",
    "plan": "plan the swarm trajectory (formation per cell, ant colony, Dijkstra reference)",
    "study": "reproduce the paper's Table 1 (and Table 2 with --random-layouts) and Fig. 4",
    "formation": "synthesize one formation that nulls the swarm RCS toward threat sectors",
    "missions": "write one synchronized MAVLink mission per UAV from PLAN_DIR/plan.json",
    "check": "fly DIR's missions in the built-in multirotor sim; check tolerance, separation, stealth",
    "sim": "built-in multirotor sim: serve vehicles as MAVLink endpoints",
    "upload": "upload the missions of a plan to MAVLink vehicles, verify by read-back",
    "abort": "swarm-wide abort: stop every vehicle, climb to its own layer, fly to its pad, land in order",
    "sitl": "ArduCopter SITL in the loop: serve real autopilots on loopback",
    "review": "review a run log (run.mcap): plan, formations, sim verdicts, uploads, anomalies",
}
