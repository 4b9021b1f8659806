"""The command line's error handling: broken command modules, user errors, bugs."""

from __future__ import annotations

import importlib
import pickle
import sys
import textwrap
import uuid

import pytest

from experiments import cli
from synth import errors

FAKE_COMMAND = """
RAISE = None


def _run(args):
    if RAISE is not None:
        raise RAISE
    print("fake ran")
    return 0


def register(subparsers):
    p = subparsers.add_parser("fake", help="a command for the tests")
    p.set_defaults(func=_run)
"""


@pytest.fixture
def make_module(tmp_path, monkeypatch):
    """``make_module(source)`` writes a uniquely named module importable from ``tmp_path``; returns its name."""
    folder = tmp_path / "modules"
    folder.mkdir()
    monkeypatch.syspath_prepend(str(folder))
    names = []

    def make(source: str) -> str:
        name = f"fake_cli_module_{uuid.uuid4().hex[:12]}"
        (folder / f"{name}.py").write_text(textwrap.dedent(source))
        importlib.invalidate_caches()
        names.append(name)
        return name

    yield make
    for name in names:
        sys.modules.pop(name, None)


@pytest.fixture
def fake_command(make_module, monkeypatch):
    """The ``fake`` subcommand as the only command; set ``.RAISE`` on the returned module to make it raise."""
    name = make_module(FAKE_COMMAND)
    monkeypatch.setattr(cli, "COMMAND_MODULES", (name,))
    return importlib.import_module(name)


def test_fake_command_runs(fake_command, capsys):
    assert cli.main(["fake"]) == 0
    assert capsys.readouterr().out == "fake ran\n"


def test_unknown_subcommand_is_an_argparse_error_naming_it(fake_command, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["no-such-command"])
    assert exit_info.value.code == 2
    assert "invalid choice: 'no-such-command'" in capsys.readouterr().err


def _load_failure(capsys) -> str:
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["fake"])
    assert exit_info.value.code not in (0, None)
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("audible-shapes: error: cannot load command module ")
    return lines[0]


@pytest.mark.parametrize("missing", ["experiments.no_such_command_module", "no_such_package_for_cli.commands"])
def test_a_missing_command_module_is_an_error_naming_it(fake_command, monkeypatch, capsys, missing):
    monkeypatch.setattr(cli, "COMMAND_MODULES", (fake_command.__name__, missing))
    line = _load_failure(capsys)
    assert repr(missing) in line and "ModuleNotFoundError" in line


def test_a_command_module_that_raises_at_import_is_an_error_naming_it_and_the_exception(make_module, monkeypatch,
                                                                                        capsys):
    broken = make_module("raise RuntimeError('boom at import')\n")
    monkeypatch.setattr(cli, "COMMAND_MODULES", (make_module(FAKE_COMMAND), broken))
    line = _load_failure(capsys)
    assert repr(broken) in line and "RuntimeError: boom at import" in line


def test_a_command_module_with_a_missing_dependency_names_the_module_and_the_dependency(make_module, monkeypatch,
                                                                                        capsys):
    broken = make_module("import no_such_dependency_for_cli\n")
    monkeypatch.setattr(cli, "COMMAND_MODULES", (broken,))
    line = _load_failure(capsys)
    assert repr(broken) in line and "No module named 'no_such_dependency_for_cli'" in line


def test_a_command_module_without_register_is_an_error(make_module, monkeypatch, capsys):
    empty = make_module("X = 1\n")
    monkeypatch.setattr(cli, "COMMAND_MODULES", (empty,))
    line = _load_failure(capsys)
    assert repr(empty) in line and "register" in line


class LocalConfigError(errors.ConfigError):
    """A project error defined elsewhere, deriving from one in synth.errors."""


@pytest.mark.parametrize(
    "exc, message",
    [
        (errors.ConfigError("unknown key 'x'"), "unknown key 'x'"),
        (errors.MeshError("mesh file not found: a.obj"), "mesh file not found: a.obj"),
        (errors.ModalError("eigensolve failed"), "eigensolve failed"),
        (errors.AudioError("bad impulse"), "bad impulse"),
        (errors.RenderError("bad fps"), "bad fps"),
        (LocalConfigError("from another module"), "from another module"),
        (errors.ConfigError("two\nlines"), "two lines"),
        (FileNotFoundError(2, "No such file or directory", "/no/such/file.yaml"),
         "/no/such/file.yaml: No such file or directory"),
        (FileExistsError(17, "File exists", "/some/file"), "/some/file: File exists"),
        (NotADirectoryError(20, "Not a directory", "/some/file/sub"), "/some/file/sub: Not a directory"),
        (IsADirectoryError(21, "Is a directory", "/some/folder"), "/some/folder: Is a directory"),
        (PermissionError(13, "Permission denied", "/root/x"), "/root/x: Permission denied"),
        (FileNotFoundError("no dataset in /data"), "no dataset in /data"),
    ],
)
def test_user_errors_print_one_line_and_return_2(fake_command, monkeypatch, capsys, exc, message):
    monkeypatch.setattr(fake_command, "RAISE", exc)
    assert cli.main(["fake"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err == f"audible-shapes fake: error: {message}\n"


@pytest.mark.parametrize("exc", [ValueError("bug"), TypeError("bug"), KeyError("bug"), RuntimeError("bug"),
                                 OSError("bug")])
def test_other_exceptions_are_bugs_and_keep_their_traceback(fake_command, monkeypatch, capsys, exc):
    monkeypatch.setattr(fake_command, "RAISE", exc)
    with pytest.raises(type(exc), match="bug") as exc_info:
        cli.main(["fake"])
    assert exc_info.value is exc
    # the traceback reaches into the command that raised it
    assert exc_info.traceback[-1].name == "_run"
    assert str(exc_info.traceback[-1].path) == fake_command.__file__
    assert "error:" not in capsys.readouterr().err


def test_project_errors_share_a_base_and_keep_their_builtin_bases():
    for name, builtin in [("ConfigError", ValueError), ("MeshError", ValueError), ("ModalError", RuntimeError),
                          ("AudioError", ValueError), ("RenderError", ValueError)]:
        cls = getattr(errors, name)
        assert issubclass(cls, errors.AudibleShapesError) and issubclass(cls, builtin), name
        again = pickle.loads(pickle.dumps(cls("message")))  # errors cross process boundaries (workers, Ray)
        assert type(again) is cls and str(again) == "message"
    assert not issubclass(errors.AudibleShapesError, (ValueError, RuntimeError))
    for name in errors.__all__:
        cls = getattr(errors, name)
        if issubclass(cls, Exception) and not issubclass(cls, Warning):
            assert issubclass(cls, errors.AudibleShapesError), name


def test_generate_into_an_existing_file_fails_fast_naming_it(tmp_path, capsys):
    target = tmp_path / "taken.txt"
    target.write_text("keep me\n")
    assert cli.main(["generate", "tiny", "--n", "2", "-o", str(target)]) == 2
    err = capsys.readouterr().err
    assert err.splitlines() == [f"audible-shapes generate: error: {target}: File exists"]
    assert target.read_text() == "keep me\n"
    assert [p.name for p in tmp_path.iterdir()] == ["taken.txt"]


def test_generate_below_an_existing_file_fails_fast_naming_the_path(tmp_path, capsys):
    target = tmp_path / "taken.txt"
    target.write_text("keep me\n")
    assert cli.main(["generate", "tiny", "--n", "2", "-o", str(target / "data")]) == 2
    err = capsys.readouterr().err
    assert err.splitlines() == [f"audible-shapes generate: error: {target / 'data'}: Not a directory"]
    assert target.read_text() == "keep me\n"
    assert [p.name for p in tmp_path.iterdir()] == ["taken.txt"]


def test_a_closed_pipe_ends_quietly():
    """``audible-shapes scenarios | head -1``: no BrokenPipeError traceback when the reader stops early."""
    import subprocess
    import sys

    done = subprocess.run(f"'{sys.executable}' -m experiments.cli scenarios | head -1", shell=True,
                          capture_output=True, text=True, timeout=300)
    assert done.stdout.count("\n") == 1
    assert "Traceback" not in done.stderr and "BrokenPipeError" not in done.stderr


def test_the_command_table_is_what_the_modules_register():
    import argparse

    registered = {}
    for name in cli.COMMAND_MODULES:
        parser = argparse.ArgumentParser()
        subparsers = parser.add_subparsers(dest="command")
        importlib.import_module(name).register(subparsers)
        registered.update({command: name for command in subparsers.choices})
    assert cli.COMMANDS == registered


def test_a_generation_command_line_loads_no_torch():
    """A spawned generation worker imports the CLI again: neither it nor ``generate``'s parser may pull in torch."""
    import subprocess

    code = ("import sys; from experiments import cli; cli.build_parser((cli.COMMANDS['generate'],)); "
            "print(sorted(m for m in ('torch', 'av_models') if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True)
    assert done.stdout.strip() == "[]"


def test_a_checkpoint_error_is_a_user_error(fake_command, monkeypatch, capsys):
    from av_models.checkpoint import CheckpointError

    monkeypatch.setattr(fake_command, "RAISE", CheckpointError("run.pt: not a checkpoint"))
    assert cli.main(["fake"]) == 2
    assert capsys.readouterr().err == "audible-shapes fake: error: run.pt: not a checkpoint\n"
