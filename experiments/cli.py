"""The ``audible-shapes`` command line.

Each subcommand lives in its own module of this package, which exposes
``register(subparsers)``: it adds its parser and sets ``func`` (taking the parsed
arguments and returning an exit code).

Errors: the project's own errors (:class:`synth.errors.AudibleShapesError` and its subclasses)
and the operating-system errors a user causes (a missing input, an output path that is a file, no
permission) print one line, ``audible-shapes CMD: error: MESSAGE``, and exit with status 2. Any
other exception is a bug and keeps its traceback. A command module that cannot be imported stops
the program with one line naming the module and the error (status 1), rather than silently
dropping its subcommands.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from typing import Sequence

from synth.errors import AudibleShapesError

__all__ = ["main", "build_parser", "USER_ERRORS", "COMMANDS"]

#: Modules that contribute subcommands, in the order they appear in ``--help``.
COMMAND_MODULES = (
    "experiments.modal_cmds",
    "experiments.calibrate_cmd",
    "experiments.shapes_cmd",
    "experiments.scene_cmd",
    "experiments.generate_cmd",
    "experiments.radiation_cmd",
    "experiments.realdata_cmd",
    "experiments.train",
    "experiments.extract",
    "experiments.probe",
    "experiments.evaluate_cmd",
    "experiments.bench",
    "experiments.quickstart",
    "experiments.paper",
    "experiments.validation",
    "experiments.report",
)

#: Each subcommand and the module that registers it.  A command line that names one imports only that module,
#: so that ``generate`` (and each generation worker it spawns, which imports this module again) starts without
#: torch; ``--help`` and anything unknown build the full parser.  tests/test_cli.py checks the table against what
#: the modules register.
COMMANDS = {
    "materials": "experiments.modal_cmds", "modes": "experiments.modal_cmds", "strike": "experiments.modal_cmds",
    "calibrate": "experiments.calibrate_cmd", "shapes": "experiments.shapes_cmd",
    "scenarios": "experiments.scene_cmd", "scene": "experiments.scene_cmd",
    "generate": "experiments.generate_cmd", "export": "experiments.generate_cmd",
    "band-audit": "experiments.generate_cmd", "radiation": "experiments.radiation_cmd",
    "realdata": "experiments.realdata_cmd", "train": "experiments.train", "extract": "experiments.extract",
    "transfer": "experiments.probe", "evaluate": "experiments.evaluate_cmd", "bench": "experiments.bench",
    "quickstart": "experiments.quickstart", "experiment": "experiments.paper",
    "validation": "experiments.validation", "report": "experiments.report",
}

#: Exceptions reported as a one-line user error (exit status 2); anything else is a bug and propagates.  Also
#: ``av_models.checkpoint.CheckpointError`` once that module is loaded (av_models does not import synth.errors,
#: tests/test_layering.py; importing it here would load torch for every command).
USER_ERRORS = (
    AudibleShapesError,
    FileNotFoundError,
    FileExistsError,
    NotADirectoryError,
    IsADirectoryError,
    PermissionError,
)

#: Exit status when a command module cannot be loaded (a broken install or checkout, not a usage error).
LOAD_ERROR_STATUS = 1


def _load_error(name: str, problem: str) -> SystemExit:
    print(f"audible-shapes: error: cannot load command module {name!r}: {problem}", file=sys.stderr)
    return SystemExit(LOAD_ERROR_STATUS)


def _describe(exc: BaseException) -> str:
    """One line for an exception: ``PATH: reason`` for an OS error about a path, else its message."""
    if isinstance(exc, OSError) and exc.strerror and exc.filename is not None:
        where = f"{exc.filename} -> {exc.filename2}" if exc.filename2 is not None else str(exc.filename)
        return f"{where}: {exc.strerror}"
    text = " ".join(line.strip() for line in str(exc).splitlines() if line.strip())
    return text or type(exc).__name__


def _user_errors() -> tuple[type[BaseException], ...]:
    checkpoint = sys.modules.get("av_models.checkpoint")
    return USER_ERRORS + ((checkpoint.CheckpointError,) if checkpoint is not None else ())


def build_parser(modules: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The parser of ``modules``' commands (default: all, :data:`COMMAND_MODULES`); exits (status 1, one line on
    stderr) if a command module is missing or fails to import."""
    parser = argparse.ArgumentParser(
        prog="audible-shapes",
        description="Physically based audio-visual synthesis of rigid objects, and object perception from it.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    subparsers.required = True
    for name in COMMAND_MODULES if modules is None else modules:
        try:
            module = importlib.import_module(name)
        except Exception as exc:  # any failure at import time (missing module or dependency, a bug in it)
            raise _load_error(name, f"{type(exc).__name__}: {_describe(exc)}") from exc
        register = getattr(module, "register", None)
        if not callable(register):
            raise _load_error(name, "it has no register(subparsers) function")
        register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    module = COMMANDS.get(argv[0]) if argv else None
    parser = build_parser((module,) if module in COMMAND_MODULES else None)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except BrokenPipeError:
        # the reader went away (``audible-shapes scenarios | head``): stop quietly, as a Unix tool does
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except Exception as exc:
        if not isinstance(exc, _user_errors()):
            raise
        print(f"audible-shapes {args.command}: error: {_describe(exc)}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
