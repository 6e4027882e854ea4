"""Render ``benchmarks/RESULTS.md`` from the result files the benchmarks write.

Every ``outputs/bench/<part>.json`` (see ``benchmarks.common.write_result``) carries a
``title``, a ``table`` of measures (ours, the reference measured in the same run, the ratio,
the goal) and a ``scaling`` list; this module turns them into one Markdown page.
"""

from __future__ import annotations

import json
from pathlib import Path

from benchmarks.common import RESULTS_DIR
from core.machine import machine_line

ORDER = ("synthetic", "segmentation", "training", "mapping", "geometry", "planning")


def _fmt(value: object) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return f"{value:,}"
    if isinstance(value, float):
        if value != value:  # NaN
            return "-"
        magnitude = abs(value)
        if magnitude >= 1000:
            return f"{value:,.0f}"
        if magnitude >= 10:
            return f"{value:.1f}"
        if magnitude >= 0.01 or magnitude == 0:
            return f"{value:.3g}" if magnitude < 1 else f"{value:.2f}"
        return f"{value:.2e}"
    return str(value)


def _table(header: list[str], rows: list[list[object]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(_fmt(v) for v in row) + " |" for row in rows]
    return lines


def _section(result: dict) -> list[str]:
    lines = [f"## {result.get('title', result['part'])}", ""]
    machine = result["machine"]
    lines.append(f"Machine: {machine_line(machine)}; measured {machine.get('date', '?')}.")
    lines.append("")
    rows = [
        [r.get("measure"), r.get("ours"), r.get("unit"), r.get("reference"), r.get("reference_name"),
         r.get("ratio"), r.get("goal"), r.get("note")]
        for r in result.get("table", [])
    ]
    if rows:
        header = ["measure", "ours", "unit", "reference", "reference is", "ratio", "goal", "note"]
        lines += _table(header, rows)
        lines.append("")
    for note in result.get("notes", []):
        lines.append(f"- {note}")
    if result.get("notes"):
        lines.append("")
    return lines


SCALING = "## How cost grows with the work"


def _scaling(results: list[dict], kept_rows: list[str]) -> list[str]:
    rows = [[r.get("title", r["part"]), s.get("work"), s.get("measure"), s.get("value"), s.get("unit")]
            for r in results for s in r.get("scaling", [])]
    if not rows and not kept_rows:
        return []
    header = ["stage", "work", "measure", "value", "unit"]
    table = _table(header, rows)
    return [SCALING, "", *table[:2], *kept_rows, *table[2:], ""]


def _sections(text: str) -> list[tuple[str, list[str]]]:
    """The ``## `` sections of a RESULTS.md page: (header line, the lines up to the next header)."""
    out: list[tuple[str, list[str]]] = []
    for line in text.splitlines():
        if line.startswith("## "):
            out.append((line, []))
        elif out:
            out[-1][1].append(line)
    return out


def load_results(folder: Path = RESULTS_DIR) -> list[dict]:
    """All result files, in pipeline order (unknown parts last, by name)."""
    results = [json.loads(p.read_text()) for p in sorted(folder.glob("*.json"))]
    rank = {name: i for i, name in enumerate(ORDER)}
    return sorted(results, key=lambda r: (rank.get(r["part"], len(ORDER)), r["part"]))


def render_results(folder: Path = RESULTS_DIR, previous: str = "") -> str:
    """The whole RESULTS.md page. Sections of the ``previous`` page whose result file is not in
    ``folder`` (a benchmark run on another machine, or not run this time) are kept as they were,
    in place, so that running one benchmark rewrites only its own section."""
    results = load_results(folder)
    fresh = {f"## {r.get('title', r['part'])}": _section(r) for r in results}
    old = _sections(previous)
    titles = {r.get("title", r["part"]) for r in results}
    kept_scaling = [line for header, body in old if header == SCALING for line in body
                    if line.startswith("| ") and not line.startswith("| stage ")
                    and line.split("|")[1].strip() not in titles]
    lines = [
        "# Benchmark results",
        "",
        "Written by `make bench` (`python -m benchmarks`) from `outputs/bench/*.json`; do not edit by hand.",
        "Each table compares our code with a reference measured in the same run on the same input;",
        "ratio = how many times better ours is (faster, or smaller error). Timings on shared machines",
        "are noisy: the ratios are the robust figures.",
        "",
    ]
    if not results and not old:
        lines.append("No results yet: run `make bench`.")
    placed = set()
    for header, body in old:
        if header == SCALING:
            continue
        if header in fresh:
            lines += fresh[header]
            placed.add(header)
        else:
            lines += [header, *body]
    for header, section in fresh.items():
        if header not in placed:
            lines += section
    lines += _scaling(results, kept_scaling)
    return "\n".join(lines).rstrip() + "\n"
