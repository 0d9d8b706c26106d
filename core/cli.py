"""The ``hoi`` command line.

Subcommands live in modules ``core/cli_<topic>.py``, each with an
``add_commands(subparsers)`` function; this module collects them. Every
subcommand is a thin wrapper around core functions. Errors the user can fix
(HoiError) print one clear line on stderr and exit with status 2, no
traceback. ``make setup`` writes the launcher ``.venv/bin/hoi``.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from pathlib import Path

from .errors import HoiError

VERSION = "0.1.0"


def command_modules() -> list[str]:
    """Names of the subcommand modules ``core.cli_*`` (not the shared helpers)."""
    folder = Path(__file__).resolve().parent
    return sorted(m.name for m in pkgutil.iter_modules([str(folder)])
                  if m.name.startswith("cli_") and m.name != "cli_common")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hoi", description="HOI Animator: capture, learn and synthesize hand-object interaction.")
    parser.add_argument("--version", action="version", version=f"hoi {VERSION}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in command_modules():
        importlib.import_module(f"{__package__}.{name}").add_commands(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except HoiError as exc:
        print(f"hoi {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
