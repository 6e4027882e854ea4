"""Run every ``benchmarks/bench_*.py`` and rewrite ``benchmarks/RESULTS.md`` (``make bench``).

Usage: ``python -m benchmarks [NAME ...]`` runs the named benchmarks (``synthetic``,
``mapping``, ...) or all of them; ``--render-only`` rewrites RESULTS.md from the result files
already in ``outputs/bench/``. A failing benchmark is reported and the others still run, and the
command then exits 1. ``--results-dir`` and ``--page`` read and write elsewhere (tests).
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

from benchmarks.common import RESULTS_DIR
from benchmarks.results import render_results
from core.cli import ArgumentParser
from core.io import write_text

HERE = Path(__file__).resolve().parent


def discover() -> list[str]:
    """Names of the benchmark modules, ``bench_synthetic.py`` -> ``synthetic``."""
    return sorted(p.stem.removeprefix("bench_") for p in HERE.glob("bench_*.py"))


def run(name: str) -> bool:
    """Run one benchmark in its own process; True when it exited cleanly."""
    print(f"== benchmark {name}", flush=True)
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", f"benchmarks.bench_{name}"], cwd=HERE.parent)
    print(f"== {name}: exit {proc.returncode} after {time.perf_counter() - start:.0f} s", flush=True)
    return proc.returncode == 0


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="python -m benchmarks", description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", help=f"benchmarks to run (default: all of {discover()})")
    parser.add_argument("--render-only", action="store_true", help="only rewrite RESULTS.md")
    parser.add_argument("--results-dir", type=Path, default=RESULTS_DIR,
                        help=f"the benchmarks' result files (default {RESULTS_DIR})")
    parser.add_argument("--page", type=Path, default=HERE / "RESULTS.md", help="the page written")
    args = parser.parse_args(argv)
    names = args.names or discover()
    unknown = sorted(set(names) - set(discover()))
    if unknown:
        parser.error(f"unknown benchmarks {unknown}; known: {discover()}")
    failed = [] if args.render_only else [n for n in names if not run(n)]
    page = args.page
    write_text(page, render_results(args.results_dir, previous=page.read_text() if page.is_file() else ""))
    print(f"wrote {page}")
    if failed:
        print(f"failed benchmarks: {failed}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
