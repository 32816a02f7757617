"""`unicontact` command line: one module per subcommand, each with `register(subparsers)`.

A subcommand module defines `register(subparsers) -> None`, which adds its parser and
sets `func=handler` (handler(args) -> int exit status). Add new modules to COMMANDS:
a bare name is a module of this package; a dotted name is imported as written (commands
that live with the launch code in unicontact_bringup: replay, demo).
Imports of heavy libraries happen inside handlers so `unicontact --help` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# Subcommand modules, in --help order (relative to this package).
COMMANDS = [
    "robots_cmd",
    "synthesize_cmd",
    "simcheck_cmd",
    "bench_cmd",
    "dataset_cmd",
    "train_cmd",
    "eval_cmd",
    "unicontact_bringup.cli_bags",
    "unicontact_bringup.cli_replay",
    "unicontact_bringup.cli_demo",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="unicontact",
        description="UniContact: contact synthesis for arbitrary manipulators "
                    "(object cloud + target wrench + URDF -> contacts, forces, joints).")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        module = name if "." in name else f"{__name__}.{name}"
        importlib.import_module(module).register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
