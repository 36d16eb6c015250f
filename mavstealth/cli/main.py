"""The ``mavstealth`` command line: discovers the subcommands in ``mavstealth.cli.commands``."""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

from mavstealth import __version__
from mavstealth.cli import commands
from mavstealth.model.errors import MavstealthError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mavstealth",
        description="Stealth-aware MAVLink mission planner for UAV swarms (formation-controlled RCS).",
    )
    parser.add_argument("--version", action="version", version=f"mavstealth {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    modules = [importlib.import_module(f"{commands.__name__}.{m.name}")
               for m in pkgutil.iter_modules(commands.__path__)]
    for module in sorted(modules, key=lambda m: getattr(m, "ORDER", 100)):
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except MavstealthError as exc:
        print(f"mavstealth {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # e.g. --out names an existing file: one line naming it, not a traceback
        what = exc.strerror or str(exc)
        if exc.filename is not None:
            what = f"{exc.filename}: {what}" + (f" ({exc.filename2})" if exc.filename2 is not None else "")
        print(f"mavstealth {args.command}: error: {what}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"mavstealth {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
