"""Every command's contract for bad input (core/cli.py, docs/errors.md): one line, exit status 2."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from core.cli import BAD_INPUT, ArgumentParser, fail, message, one_line_errors
from core.config import ConfigError

REPO = Path(__file__).resolve().parents[1]


def test_messages_are_one_line_and_name_the_file(capsys) -> None:
    assert message(FileNotFoundError(2, "No such file or directory", "/x/y.png")) == (
        "/x/y.png: No such file or directory"
    )
    assert message(ValueError("a.yaml: bad\n  header")) == "a.yaml: bad header"
    assert message(KeyError("bed 9 is not on the map")) == "bed 9 is not on the map"  # no quotes
    assert message(ValueError()) == "ValueError"
    with pytest.raises(SystemExit) as exit_info:
        fail("prog", "prog: already prefixed\nsecond line")
    assert exit_info.value.code == BAD_INPUT
    assert capsys.readouterr().err == "prog: already prefixed second line\n"


def test_expected_errors_become_one_line_and_others_keep_their_traceback(capsys) -> None:
    with pytest.raises(SystemExit) as exit_info, one_line_errors("prog"):
        raise ConfigError("batch_size: must be positive, got 0")
    assert (
        exit_info.value.code == 2 and capsys.readouterr().err == "prog: batch_size: must be positive, got 0\n"
    )

    class Special(RuntimeError):
        pass

    with pytest.raises(SystemExit), one_line_errors("prog", Special):
        raise Special("named by the command")
    assert capsys.readouterr().err == "prog: named by the command\n"
    with pytest.raises(ZeroDivisionError), one_line_errors("prog"):  # a bug is not an input error
        _ = 1 / 0


def test_hydra_full_error_shows_the_traceback(monkeypatch) -> None:
    monkeypatch.setenv("HYDRA_FULL_ERROR", "1")
    with pytest.raises(ConfigError), one_line_errors("prog"):
        raise ConfigError("key: bad")


def test_argparse_usage_errors_are_one_line(capsys) -> None:
    parser = ArgumentParser(prog="python -m tool")
    parser.add_argument("folder")
    with pytest.raises(SystemExit) as exit_info:
        parser.parse_args([])
    assert exit_info.value.code == 2
    assert capsys.readouterr().err == (
        "python -m tool: error: the following arguments are required: folder (see --help)\n"
    )


def test_hydra_errors_of_composition_and_of_the_task_are_one_line(tmp_path) -> None:
    """Through a real Hydra program: an unknown key (Hydra's own error), a key outside the schema
    and a missing file (the task's) each give one line and exit 2; the empty run folder goes."""
    for override, expected in (
        ("foo=1", "python -m planning: Could not override 'foo'. To append to your config use +foo=1"),
        ("+foo=1", "python -m planning: foo: Key 'foo' not in 'PlanConfig'"),
        (f"map={tmp_path / 'none.yaml'}", "none.yaml: grid map header not found"),
    ):
        run_dir = tmp_path / "run"
        done = subprocess.run(
            [
                sys.executable,
                "-m",
                "planning",
                override,
                f"hydra.run.dir={run_dir}",
                f"output_dir={tmp_path / 'out'}",
            ],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert done.returncode == 2, done.stderr
        assert done.stderr.count("\n") == 1 and expected in done.stderr, done.stderr
        assert not run_dir.exists() and not (tmp_path / "out").exists()
