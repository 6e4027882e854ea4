"""Run several command lines of one entry point in one Python process, as the user's shell would
run each (``python SCRIPT ARGS`` or ``python -m MODULE ARGS``), for tests/test_cli_errors.py:
the imports (torch, transformers) are paid once per command instead of once per bad input.

    python tests/cli_rows.py JOBS.json RESULTS.json

JOBS.json is a list of ``{"argv": [...], "env": {...}}`` (argv without the interpreter); each
result is ``{"returncode", "stdout", "stderr"}``, the returncode the one the process would exit
with (an uncaught exception: 1, its traceback on stderr).
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import runpy
import sys
import traceback


def run_one(argv: list[str], env: dict[str, str]) -> dict:
    saved_env, saved_argv, saved_path = dict(os.environ), sys.argv, list(sys.path)
    # what the interpreter puts first on the path: the script's folder, or for -m the working
    # folder (the repository: its packages import without the project being installed)
    sys.path.insert(0, os.getcwd() if argv[0] == "-m" else os.path.dirname(os.path.abspath(argv[0])))
    out, err = io.StringIO(), io.StringIO()
    code = 0
    os.environ.update(env)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            if argv[0] == "-m":
                sys.argv = [argv[1], *argv[2:]]
                runpy.run_module(argv[1], run_name="__main__", alter_sys=True)
            else:
                sys.argv = list(argv)
                runpy.run_path(argv[0], run_name="__main__")
    except SystemExit as exit_:
        if isinstance(exit_.code, str):  # sys.exit("message"): printed, status 1
            err.write(exit_.code + "\n")
        code = exit_.code if isinstance(exit_.code, int) else int(exit_.code is not None)
    except BaseException:  # noqa: BLE001 - what the interpreter would print for any uncaught error
        err.write(traceback.format_exc())
        code = 1
    finally:
        sys.argv = saved_argv
        sys.path[:] = saved_path
        os.environ.clear()
        os.environ.update(saved_env)
        if "hydra" in sys.modules:  # the next command's hydra.main starts afresh
            from hydra.core.global_hydra import GlobalHydra

            GlobalHydra.instance().clear()
    return {"returncode": code, "stdout": out.getvalue(), "stderr": err.getvalue()}


def main() -> None:
    jobs = json.loads(open(sys.argv[1]).read())
    results = [run_one(job["argv"], job["env"]) for job in jobs]
    with open(sys.argv[2], "w") as f:
        json.dump(results, f)


if __name__ == "__main__":
    main()
