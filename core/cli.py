"""How every command ends: one line on stderr and a known exit status (docs/errors.md).

Exit statuses, the same for every entry point:

- ``0`` (``DONE``): the command did what it was asked;
- ``1`` (``NOT_DONE``): it ran, but the task was not done (``python -m planning``: a leg left
  undone; ``python -m demo``: a stage failed), after writing its outputs and saying why; an
  unexpected exception (a bug) also exits 1, with its traceback;
- ``2`` (``BAD_INPUT``): an expected error of the input (a bad config value, a missing or
  malformed file, ...): ``PROG: message`` on one line naming the file or the key, no traceback,
  before anything is written or with nothing already written damaged.

Usage::

    @hydra_main("python -m planning", "plan", BedNotFoundError)  # Hydra programs (conf/plan.yaml)
    def main(cfg: DictConfig) -> None:
        ...
        if undone:
            fail("python -m planning", "2 of 3 legs done; ...", NOT_DONE)

    parser = ArgumentParser(prog="python -m engine.sweep")  # argparse programs
    with one_line_errors(parser.prog):
        ...

``EXPECTED`` (``ValueError``, hence ``core.config.ConfigError``, and ``OSError``, hence
``FileNotFoundError``) plus the extra exception types a command names are expected errors;
anything else is a bug and keeps its traceback. ``HYDRA_FULL_ERROR=1`` in the environment
shows the traceback of every error, expected or not, for every command. OpenCV's own log lines
(``[ERROR:0] ... readHeader``, printed beside the error our readers raise for the same file) are
off in every command unless ``OPENCV_LOG_LEVEL`` is set.
"""

from __future__ import annotations

import argparse
import functools
import inspect
import os
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, NoReturn

from core.config import CONF_DIR, omegaconf_message

DONE, NOT_DONE, BAD_INPUT = 0, 1, 2

#: Errors of the input, not of the code: ``ConfigError`` is a ``ValueError``; ``OSError``
#: covers ``FileNotFoundError``, ``NotADirectoryError``, ``PermissionError``, ...
EXPECTED: tuple[type[BaseException], ...] = (ValueError, OSError)

# read by OpenCV when it first logs, so this holds even when cv2 is already imported
os.environ.setdefault("OPENCV_LOG_LEVEL", "OFF")

_DEBUG_ENV = "HYDRA_FULL_ERROR"
#: Set beside ``HYDRA_FULL_ERROR`` while ``hydra_main`` has set it, so that the commands a run
#: starts (the demo's stages) do not take it for the user's request for tracebacks.
_SET_BY_US = "GREENHOUSE_CLI_SET_HYDRA_FULL_ERROR"


def message(err: BaseException) -> str:
    """``err`` as one line: an ``OSError`` as ``file: reason``, Hydra's and OmegaConf's errors
    without their indented key details, every other message with its lines joined."""
    if isinstance(err, OSError) and err.filename is not None and err.strerror:
        return f"{err.filename}: {err.strerror}"
    text = omegaconf_message(err) if _is_omegaconf(err) else None
    if text is None and isinstance(err, KeyError) and len(err.args) == 1:  # str(KeyError) quotes its message
        text = err.args[0]
    text = str(text if text is not None else err)
    cause = err.__cause__
    if cause is not None and _is_omegaconf(cause):
        text += f" ({message(cause)})"
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    return " ".join(lines) or type(err).__name__


def fail(prog: str, err: BaseException | str, status: int = BAD_INPUT) -> NoReturn:
    """Print ``PROG: message`` on one line to stderr and exit with ``status``."""
    text = err if isinstance(err, str) else message(err)
    text = " ".join(text.split("\n"))
    if not text.startswith(f"{prog}:"):
        text = f"{prog}: {text}"
    print(text, file=sys.stderr, flush=True)
    sys.exit(status)


@contextmanager
def one_line_errors(prog: str, *extra: type[BaseException]) -> Iterator[None]:
    """Turn an expected error (``EXPECTED`` or ``extra``) raised in the body into ``fail(prog,
    err)``: one line, exit status 2. Other exceptions pass unchanged."""
    if _debug():
        yield
        return
    try:
        yield
    except (*EXPECTED, *extra, *_config_errors()) as err:
        fail(prog, err)


def hydra_main(prog: str, config_name: str, *extra: type[BaseException]) -> Callable:
    """``hydra.main`` on ``conf/CONFIG_NAME.yaml`` whose expected errors, those of Hydra's own
    config composition included (an unknown key, a bad override), end in one line and exit
    status 2 (``one_line_errors``). A run folder Hydra created and the run left empty is removed."""

    def decorate(task: Callable[[Any], Any]) -> Callable[..., Any]:
        import hydra

        @functools.wraps(task)
        def job(cfg: Any) -> Any:
            try:
                return task(cfg)
            except BaseException:
                _remove_empty_run_dir()
                raise

        if job.__module__ == "__main__":  # Hydra names the job after the module, or else the file
            job.__module__ = Path(inspect.getfile(task)).stem  # of the function: keep the task's
        hydra_job = hydra.main(version_base="1.3", config_path=CONF_DIR, config_name=config_name)(job)

        @functools.wraps(task)
        def entry(*args: Any, **kwargs: Any) -> Any:
            if _debug():
                return hydra_job(*args, **kwargs)
            # Hydra then re-raises its errors and the job's instead of printing a traceback
            os.environ.update({_DEBUG_ENV: "1", _SET_BY_US: "1"})
            stderr = sys.stderr
            sys.stderr = _WithoutHydraJobLine(stderr)
            try:
                with one_line_errors(prog, *extra):
                    return hydra_job(*args, **kwargs)
            finally:
                sys.stderr = stderr
                os.environ.pop(_DEBUG_ENV, None)
                os.environ.pop(_SET_BY_US, None)

        return entry

    return decorate


class ArgumentParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` whose usage errors are one line (``PROG: error: ...``) with
    exit status 2, like every other bad input (``--help`` still prints the usage)."""

    def error(self, message: str) -> NoReturn:
        fail(self.prog, f"error: {message} (see --help)")


class _WithoutHydraJobLine:
    """``sys.stderr`` without the line Hydra writes before re-raising a job's error
    (``Error executing job with overrides: [...]``), so that the error stays one line."""

    _PREFIX = "Error executing job with overrides:"

    def __init__(self, stream: Any) -> None:
        self._stream = stream

    def write(self, text: str) -> int:
        return len(text) if text.startswith(self._PREFIX) else self._stream.write(text)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


def _debug() -> bool:
    """The user asked for tracebacks (``HYDRA_FULL_ERROR=1`` not set by ``hydra_main``)."""
    return os.environ.get(_DEBUG_ENV) == "1" and os.environ.get(_SET_BY_US) != "1"


def _config_errors() -> tuple[type[BaseException], ...]:
    """Hydra's and OmegaConf's errors, when those libraries are loaded (the argparse commands
    need neither)."""
    found: list[type[BaseException]] = []
    if "hydra" in sys.modules:
        from hydra.errors import HydraException

        found.append(HydraException)
    if "omegaconf" in sys.modules:
        from omegaconf.errors import OmegaConfBaseException

        found.append(OmegaConfBaseException)
    return tuple(found)


def _is_omegaconf(err: BaseException) -> bool:
    return type(err).__module__.startswith("omegaconf")


def _remove_empty_run_dir() -> None:
    """Remove the run folder of the failed Hydra job if nothing was written into it."""
    from hydra.core.hydra_config import HydraConfig

    run_dir = Path(HydraConfig.get().runtime.output_dir)
    if run_dir.is_dir() and not any(run_dir.iterdir()):
        run_dir.rmdir()
