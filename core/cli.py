"""How every command ends: one line on stderr and a known exit status (docs/errors.md).

Exit statuses, the same for every entry point:

- ``0`` (``DONE``): the command did what it was asked;
- ``1`` (``NOT_DONE``): it ran, but the task was not done (``python -m planning``: a leg left
  undone; ``python -m demo``: a stage failed), after writing its outputs and saying why; an
  unexpected exception (a bug) also exits 1, with its traceback;
- ``2`` (``BAD_INPUT``): an expected error of the input (a bad config value, a missing or
  malformed file, ...): ``PROG: message`` on one line naming the file or the key, no traceback,
  before anything is written or with nothing already written damaged.

A Hydra multirun (``-m``) ends the same way: its first job that meets a bad input stops the
sweep. After a bad input, what Hydra itself wrote for the run (run or sweep folder, job log,
``multirun.yaml``) is undone by ``NoPartialOutput``, a Hydra callback every command's config
lists; a folder that was there before is never removed.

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
    status 2 (``one_line_errors``), in a single run and in a multirun (``-m``) alike.

    In a multirun the first job that meets a bad input stops the sweep (no later job starts;
    joblib stops the jobs it runs beside it). After a bad input, what Hydra wrote for the
    run is undone (``NoPartialOutput``, which the command's config must list under
    ``hydra/callbacks``): a folder it created and that holds nothing else goes, a folder that was
    there before stays, whatever it holds."""

    def decorate(task: Callable[[Any], Any]) -> Callable[..., Any]:
        import hydra

        @functools.wraps(task)
        def job(cfg: Any) -> Any:
            try:
                result = task(cfg)
            except BaseException as err:
                bad = _bad_input(err, extra)
                _undo(_undo_job, bad)
                if not bad or isinstance(err, SystemExit):  # a bug, or fail() has printed its line
                    raise
                # not an Exception: Hydra's launchers let it through instead of going on to the
                # next job; it carries the line, which pickles across a launcher's processes
                raise _BadInput(message(err)) from err
            if _GUARD is not None:
                _GUARD.finished += 1
            return result

        if job.__module__ == "__main__":  # Hydra names the job after the module, or else the file
            job.__module__ = Path(inspect.getfile(task)).stem  # of the function: keep the task's
        hydra_job = hydra.main(version_base="1.3", config_path=CONF_DIR, config_name=config_name)(job)

        @functools.wraps(task)
        def entry(*args: Any, **kwargs: Any) -> Any:
            global _GUARD
            _GUARD = None  # set by this run's NoPartialOutput once Hydra has composed the config
            debug = _debug()
            stderr = sys.stderr
            if not debug:
                # Hydra then re-raises its errors and the job's instead of printing a traceback
                os.environ.update({_DEBUG_ENV: "1", _SET_BY_US: "1"})
                sys.stderr = _WithoutHydraJobLine(stderr)
            try:
                with one_line_errors(prog, *extra):
                    try:
                        return hydra_job(*args, **kwargs)
                    except BaseException as err:
                        stopped = isinstance(err, _BadInput)
                        if _GUARD is not None and (stopped or _bad_input(err, extra)):
                            _undo(_GUARD.undo_run)
                        if not stopped:
                            raise
                        if debug and err.__cause__ is not None:  # the job's own error, traceback and all
                            raise err.__cause__ from None
                        fail(prog, str(err))
            finally:
                sys.stderr = stderr
                if not debug:
                    os.environ.pop(_DEBUG_ENV, None)
                    os.environ.pop(_SET_BY_US, None)
                _GUARD = None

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


def _bad_input(err: BaseException, extra: tuple[type[BaseException], ...]) -> bool:
    """``err`` is an error of the input: an expected error, or ``fail()``'s exit with status 2."""
    if isinstance(err, SystemExit):
        return err.code == BAD_INPUT
    return isinstance(err, (*EXPECTED, *extra, *_config_errors()))


def _undo_job(hydra_files: bool) -> None:
    """After the job failed (``NoPartialOutput.undo_job``); without the callback in the config only
    the run folder goes, if empty."""
    if _GUARD is not None:
        _GUARD.undo_job(hydra_files)
    else:
        _remove_empty_run_dir()


def _undo(step: Callable[..., None], *args: Any) -> None:
    """Run a clean-up step after a failure without letting its own error hide the failure's."""
    try:
        step(*args)
    except Exception as err:  # noqa: BLE001 - the failure being reported matters more
        import warnings

        warnings.warn(f"core.cli: what Hydra wrote for the run was not all undone: {err!r}", stacklevel=2)


class _BadInput(BaseException):
    """A job met a bad input: its one line (``args[0]``), raised past Hydra's launcher."""


# ----------------------------------------------------------------- what a bad input leaves on disk

#: The running command's ``NoPartialOutput`` (in a launcher's worker process: its copy there)
_GUARD: NoPartialOutput | None = None

#: Folder entries a snapshot lists at most (a run folder ``.`` in a big working folder)
_MAX_ENTRIES = 20000


class NoPartialOutput:
    """Hydra callback that lets a run ending in a bad input leave the disk as it found it.

    Listed by every command's config (``override hydra/callbacks: no_partial_output``). Before
    Hydra writes anything for a run it notes what is there: the run folder (``hydra.run.dir``)
    or the sweep folder (``hydra.sweep.dir``), whether each of its parents exists, and the
    entries under it two (single run) or three (sweep: job folder, ``.hydra``, its files) levels
    deep, with the bytes of the files Hydra rewrites (``multirun.yaml``, ``.hydra/*.yaml``).
    After a bad input (``hydra_main``) Hydra's writes are undone:

    - the job's log file and ``hydra.output_subdir`` files: removed if the run created them, put
      back as they were if they were there (an earlier run's log, cut back to its old length);
    - a sweep's ``multirun.yaml``: the same, unless a job of this run finished (its results keep
      the sweep's record);
    - folders the run created (the run or job folder, the sweep folder, their parents) are
      removed when empty; a folder that was there before is never removed.

    Hydra calls the hooks by name, so this needs no import of Hydra.
    """

    def __init__(self) -> None:
        self.before: _Tree | None = None
        self.multirun = False
        self.finished = 0  # jobs of this run that finished in this process

    def on_run_start(self, config: Any, **kwargs: Any) -> None:
        self._start(config.hydra.run.dir, config.hydra.output_subdir, multirun=False)

    def on_multirun_start(self, config: Any, **kwargs: Any) -> None:
        self._start(config.hydra.sweep.dir, config.hydra.output_subdir, multirun=True)

    def on_job_start(self, config: Any, **kwargs: Any) -> None:
        global _GUARD
        _GUARD = self  # also in a launcher's worker process, where this is an unpickled copy

    def on_job_end(self, config: Any, **kwargs: Any) -> None:
        pass

    def on_run_end(self, config: Any, **kwargs: Any) -> None:
        pass

    def on_multirun_end(self, config: Any, **kwargs: Any) -> None:
        pass

    def _start(self, folder: Any, output_subdir: str | None, multirun: bool) -> None:
        global _GUARD
        _GUARD = self
        self.multirun = multirun
        root = Path(os.path.abspath(str(folder)))
        subdir = Path(output_subdir).name if output_subdir else None

        def keep(rel: tuple[str, ...]) -> bool:  # files Hydra rewrites in place
            return rel == ("multirun.yaml",) if multirun and len(rel) == 1 else subdir in rel[:-1]

        self.before = _Tree.take(root, depth=3 if multirun else 2, keep=keep)

    def undo_job(self, hydra_files: bool) -> None:
        """After the job failed: the folders it created and left empty go; with ``hydra_files``
        (a bad input) Hydra's log and ``output_subdir`` files of the job are put back first."""
        if self.before is None:
            return
        from hydra.core.hydra_config import HydraConfig

        hydra_cfg = HydraConfig.get()
        job_dir = Path(hydra_cfg.runtime.output_dir)
        folders = [job_dir]
        if hydra_files:
            files = _log_files(hydra_cfg)
            if hydra_cfg.output_subdir is not None:
                subdir = job_dir / hydra_cfg.output_subdir
                files += [subdir / name for name in ("config.yaml", "hydra.yaml", "overrides.yaml")]
                folders.insert(0, subdir)
            _close_log_handlers(files)
            for path in files:
                self.before.put_back(path)
        for folder in folders:
            self.before.remove_created_folders(folder)

    def undo_run(self) -> None:
        """After the command failed on a bad input: a single run's folders as in ``undo_job``;
        a sweep's ``multirun.yaml`` and the folders the sweep created, unless a job wrote
        anything (a finished job's results stay with their record)."""
        before = self.before
        if before is None:
            return
        if self.multirun:
            if self.finished or before.written_under(before.root, ignore=("multirun.yaml",)):
                return
            before.put_back(before.root / "multirun.yaml")
            before.remove_created_folders_under(before.root)
        before.remove_created_folders(before.root)


def _log_files(hydra_cfg: Any) -> list[Path]:
    """The files the job's logging writes (``hydra.job_logging``'s handlers with a filename)."""
    handlers = (hydra_cfg.job_logging or {}).get("handlers") or {}
    return [Path(os.path.abspath(str(h.filename))) for h in handlers.values() if h.get("filename")]


def _close_log_handlers(files: list[Path]) -> None:
    """Close the logging handlers writing into ``files`` (about to be removed or cut back)."""
    import logging

    targets = {str(f) for f in files}
    loggers = [logging.getLogger(), *logging.Logger.manager.loggerDict.values()]
    for logger in loggers:
        for handler in list(getattr(logger, "handlers", ())):
            if isinstance(handler, logging.FileHandler) and handler.baseFilename in targets:
                handler.close()
                logger.removeHandler(handler)


class _Tree:
    """What was on disk at ``root`` and under it, ``depth`` levels deep, at one moment: each
    entry's size and modification time (files) and, for the files ``keep`` names, its bytes."""

    def __init__(self, root: Path, depth: int) -> None:
        self.root, self.depth = root, depth
        #: root and those of its parents that did not exist (what a mkdir(parents=True) creates)
        self.missing: set[Path] = set()
        #: relative path parts -> None (folder) or (size, mtime_ns, bytes or None) (file)
        self.entries: dict[tuple[str, ...], tuple[int, int, bytes | None] | None] = {}
        self.complete = True  # False: the listing stopped at _MAX_ENTRIES, or could not be read

    @classmethod
    def take(cls, root: Path, depth: int, keep: Callable[[tuple[str, ...]], bool]) -> _Tree:
        tree = cls(root, depth)
        for path in (root, *root.parents):
            if path.exists():
                break
            tree.missing.add(path)
        if root in tree.missing:
            return tree
        try:
            level: list[tuple[Path, tuple[str, ...]]] = [(root, ())]
            for _ in range(depth):
                below: list[tuple[Path, tuple[str, ...]]] = []
                for folder, rel in level:
                    with os.scandir(folder) as found:
                        for entry in found:
                            parts = (*rel, entry.name)
                            if entry.is_dir(follow_symlinks=False):
                                tree.entries[parts] = None
                                below.append((Path(entry.path), parts))
                            else:
                                stat = entry.stat(follow_symlinks=False)
                                data = None
                                if keep(parts) and entry.is_file() and stat.st_size <= 1 << 20:
                                    data = Path(entry.path).read_bytes()
                                tree.entries[parts] = (stat.st_size, stat.st_mtime_ns, data)
                            if len(tree.entries) > _MAX_ENTRIES:
                                tree.complete = False
                                return tree
                level = below
        except OSError:
            tree.complete = False
        return tree

    def _parts(self, path: Path) -> tuple[str, ...] | None:
        try:
            return Path(os.path.abspath(path)).relative_to(self.root).parts
        except ValueError:
            return None

    def was_absent(self, path: Path) -> bool:
        """``path`` is known not to have been there (unknown counts as there)."""
        path = Path(os.path.abspath(path))
        if path in self.missing:
            return True
        parts = self._parts(path)
        if parts is None:
            return False
        if self.root in self.missing:
            return True
        if not self.complete:
            return False
        for i in range(1, min(len(parts), self.depth) + 1):
            if parts[:i] not in self.entries:
                return True
        return False

    def put_back(self, path: Path) -> None:
        """``path`` as it was: removed if it was not there; its old bytes if they were kept; cut
        back to its old length if it grew (a log file that was appended to)."""
        try:
            if self.was_absent(path):
                path.unlink(missing_ok=True)
                return
            parts = self._parts(path)
            old = self.entries.get(parts) if parts is not None else None
            if old is None or not path.is_file():
                return
            size, mtime_ns, data = old
            stat = path.stat()
            if (stat.st_size, stat.st_mtime_ns) == (size, mtime_ns):
                return
            if data is not None:
                path.write_bytes(data)
            elif stat.st_size > size:
                os.truncate(path, size)
            else:
                return
            os.utime(path, ns=(stat.st_atime_ns, mtime_ns))
        except OSError:
            pass

    def remove_created_folders(self, folder: Path) -> None:
        """Remove ``folder`` and then each parent while it was created since and is empty."""
        for path in (Path(os.path.abspath(folder)), *Path(os.path.abspath(folder)).parents):
            if not self.was_absent(path):
                return
            if not path.exists():
                continue
            try:
                path.rmdir()
            except OSError:  # not empty (or removed meanwhile by another process)
                return

    def remove_created_folders_under(self, folder: Path) -> None:
        """Remove the empty folders under ``folder`` that were created since, deepest first."""
        for current, _, _ in os.walk(folder, topdown=False):
            if self.was_absent(Path(current)):
                try:
                    Path(current).rmdir()
                except OSError:
                    pass

    def written_under(self, folder: Path, ignore: tuple[str, ...] = ()) -> bool:
        """A file under ``folder`` was added or changed since (``ignore``: names relative to the
        root not to count); files deeper than the snapshot in folders that were there count only
        when the folder is new."""
        for current, _, names in os.walk(folder):
            for name in names:
                path = Path(current) / name
                parts = self._parts(path)
                if parts is None or "/".join(parts) in ignore:
                    continue
                if self.was_absent(path):
                    return True
                old = self.entries.get(parts)
                if old is not None:
                    try:
                        stat = path.stat()
                    except OSError:
                        continue
                    if (stat.st_size, stat.st_mtime_ns) != old[:2]:
                        return True
        return False
