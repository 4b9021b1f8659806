"""The ``audible-shapes`` command line.

Each subcommand lives in its own module of this package, which exposes
``register(subparsers)``: it adds its parser and sets ``func`` (taking the parsed
arguments and returning an exit code).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys
from typing import Sequence

from synth.errors import AudioError, ConfigError, MeshError, ModalError

__all__ = ["main", "build_parser"]

#: Modules that contribute subcommands, in the order they appear in ``--help``.
COMMAND_MODULES = (
    "experiments.modal_cmds",
    "experiments.shapes_cmd",
    "experiments.scene_cmd",
    "experiments.generate_cmd",
    "experiments.realdata_cmd",
    "experiments.train",
    "experiments.extract",
    "experiments.probe",
    "experiments.bench",
    "experiments.quickstart",
    "experiments.paper",
    "experiments.validation",
    "experiments.report",
)

USER_ERRORS = (ConfigError, MeshError, ModalError, AudioError, FileNotFoundError, ValueError)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="audible-shapes",
        description="Physically based audio-visual synthesis of rigid objects, and object perception from it.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    subparsers.required = True
    for name in COMMAND_MODULES:
        if importlib.util.find_spec(name) is None:
            continue
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except USER_ERRORS as exc:
        print(f"audible-shapes {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
