"""The ``mavstealth`` command line.

The top-level parser lists every command of :data:`mavstealth.cli.commands.COMMANDS`; only the
command named on the command line is imported and registers its full parser, so ``mavstealth
--help`` and ``--version`` import no numpy, scipy or pymavlink.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from mavstealth import __version__
from mavstealth.cli.commands import COMMANDS
from mavstealth.model.errors import MavstealthError


def _chosen_command(argv: list[str]) -> str | None:
    """The command named by ``argv`` (the first argument that is not a top-level option)."""
    for arg in argv:
        if arg == "--":
            return None
        if not arg.startswith("-"):
            return arg if arg in COMMANDS else None
    return None


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The parser for ``argv``: every command listed, the one ``argv`` names (all when ``argv`` is
    None) registered in full."""
    parser = argparse.ArgumentParser(
        prog="mavstealth",
        description="Stealth-aware MAVLink mission planner for UAV swarms (formation-controlled RCS).",
    )
    parser.add_argument("--version", action="version", version=f"mavstealth {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    chosen = _chosen_command(argv) if argv is not None else None
    for name, help_text in COMMANDS.items():
        if argv is None or name == chosen:
            importlib.import_module(f"{__package__}.commands.{name}").register(sub)
        else:
            sub.add_parser(name, help=help_text, add_help=False)
    return parser


# Width of rich's tables when stdout is not a terminal (a pipe, a file, CI): rich would cut them
# at 80 columns ("24.6/31…"); a user's COLUMNS wins.
PIPED_COLUMNS = 160


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    piped = "COLUMNS" not in os.environ and not sys.stdout.isatty()
    if piped:
        os.environ["COLUMNS"] = str(PIPED_COLUMNS)
    try:
        return _main(argv)
    finally:
        if piped:
            os.environ.pop("COLUMNS", None)


def _main(argv: list[str]) -> int:
    for arg in argv:
        if arg == "--":
            break
        # argparse drops a value of "--" given as --opt=-- and hands the command an empty list,
        # past the option's type check (a TypeError deep inside instead of an error line)
        if arg.startswith("--") and arg.partition("=")[2] == "--":
            prog = " ".join(["mavstealth", *filter(None, [_chosen_command(argv)])])
            print(f"{prog}: error: {arg.partition('=')[0]} '--': not a value", file=sys.stderr)
            return 2
    parser = build_parser(argv)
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
