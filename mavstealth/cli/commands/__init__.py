"""CLI subcommands: each module defines ``ORDER`` (help order), ``register(subparsers)``.

``register`` adds its parser and sets ``func(args) -> int`` (the exit status) as default.
``mavstealth.cli.main`` discovers the modules of this package, so a new command is one new file.
"""
