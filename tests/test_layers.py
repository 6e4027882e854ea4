"""Layers point one way (read from the imports): core at the bottom, the twin a data source that
only entry points pass in, nothing importing the benchmarks, no import cycle between packages.

Violations that predate this test are listed with the file that has them; the test fails on a
new one and on a listed one that has gone (so that the list only shrinks).
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("core", "datasets", "models", "losses", "engine", "mapping", "planning", "evaluation", "deploy",
            "demo", "benchmarks")
TWIN = "datasets.synthetic"

# violations that predate the test (issue 18 removed the last ones): only ever shrink
KNOWN_TWIN_IMPORTS: set[str] = set()
KNOWN_BENCHMARK_IMPORTS: set[str] = set()
KNOWN_CYCLES: set[frozenset[str]] = set()


def _unit(path: Path) -> str:
    rel = path.relative_to(ROOT)
    if rel.parts[:2] == ("datasets", "synthetic"):
        return TWIN
    return rel.parts[0] if len(rel.parts) > 1 else rel.stem


def _imports(path: Path) -> set[str]:
    """Project modules a file imports (absolute imports), as dotted names."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module]
        out |= {n for n in names if n.split(".")[0] in PACKAGES}
    return out


def _files() -> list[Path]:
    skip = {".venv", "tests", "outputs", "data", "multirun"}
    return [p for p in ROOT.rglob("*.py") if p.relative_to(ROOT).parts[0] not in skip]


def _is_entry_point(path: Path) -> bool:
    return path.name == "__main__.py" or path.parent == ROOT


def test_core_imports_nothing_of_the_project() -> None:
    bad = {str(p.relative_to(ROOT)): sorted(m for m in _imports(p) if not m.startswith("core"))
           for p in ROOT.glob("core/*.py")}
    assert not {k: v for k, v in bad.items() if v}


def test_only_entry_points_import_the_twin() -> None:
    found = {str(p.relative_to(ROOT)) for p in _files()
             if _unit(p) != TWIN and not _is_entry_point(p) and _unit(p) not in ("benchmarks", "demo")
             and any(m.startswith(TWIN) for m in _imports(p))}
    assert found == KNOWN_TWIN_IMPORTS


def test_nothing_imports_the_benchmarks() -> None:
    found = {str(p.relative_to(ROOT)) for p in _files()
             if _unit(p) != "benchmarks" and any(m.startswith("benchmarks") for m in _imports(p))}
    assert found == KNOWN_BENCHMARK_IMPORTS


def test_no_import_cycle_between_packages() -> None:
    edges: dict[str, set[str]] = {}
    for p in _files():
        unit = _unit(p).split(".")[0]
        if unit in PACKAGES:
            edges.setdefault(unit, set()).update(m.split(".")[0] for m in _imports(p))
    cycles = {frozenset({a, b}) for a, targets in edges.items() for b in targets
              if a != b and a in edges.get(b, set())}
    assert cycles == KNOWN_CYCLES
