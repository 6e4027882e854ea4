"""The documentation stays inside the repository.

No source, config or documentation file refers to the old design files that lived outside the
repository (the design is docs/design.md), every citation of a docs/design.md section names a
section that exists, and every relative Markdown link in README.md and docs/ points to a file in
the repository.
"""

from __future__ import annotations

import re
from pathlib import Path
from urllib.parse import unquote

ROOT = Path(__file__).resolve().parents[1]
DESIGN = ROOT / "docs" / "design.md"
# spelled in two parts so that this file does not refer to them itself
OLD_DESIGN_FILES = ("DESIGN" + ".md", "INTERFACES" + ".md")
SUFFIXES = {".py", ".md", ".yaml", ".yml"}
SKIP_DIRS = {".venv", "outputs", "data", "multirun", "node_modules", "__pycache__"}

_FENCE = re.compile(r"^(```|~~~).*?^\1", re.M | re.S)
_CODE_SPAN = re.compile(r"`[^`\n]*`")
_INLINE_LINK = re.compile(r"!?\[[^\]\n]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
_REFERENCE_LINK = re.compile(r"^\s{0,3}\[[^\]\n]+\]:\s*<?(\S+?)>?(?:\s+.*)?$", re.M)
# docs/design.md, "Formats: scene.json" / docs/design.md ("Formats") / [design.md](design.md), "Parts"
_CITATION = re.compile(r"design\.md(?:\)?,\s*|\s+\()\"([^\"]+)\"")


def _repository_files() -> list[Path]:
    files = []
    for path in ROOT.rglob("*"):
        rel = path.relative_to(ROOT)
        if any(p in SKIP_DIRS or p.startswith(".") or p.endswith(".egg-info") for p in rel.parts[:-1]):
            continue
        if path.suffix in SUFFIXES and path.is_file():
            files.append(path)
    return files


def _docs() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]


def _link_targets(text: str) -> list[str]:
    text = _CODE_SPAN.sub("", _FENCE.sub("", text))
    inline = [m.group(1) for m in _INLINE_LINK.finditer(text)]
    return inline + [m.group(1) for m in _REFERENCE_LINK.finditer(text)]


def _design_sections() -> set[str]:
    sections, current = set(), None
    for line in _FENCE.sub("", DESIGN.read_text()).splitlines():
        if line.startswith("## "):
            current = line[3:].strip().replace("`", "")
            sections.add(current)
        elif line.startswith("### ") and current is not None:
            sections.add(f"{current}: {line[4:].strip().replace('`', '')}")
    return sections


def test_no_file_refers_to_the_old_design_files() -> None:
    found = {str(p.relative_to(ROOT)) for p in _repository_files()
             if any(name in p.read_text(errors="replace") for name in OLD_DESIGN_FILES)}
    assert not found, f"references to {OLD_DESIGN_FILES} (cite docs/design.md instead): {sorted(found)}"


def test_design_citations_name_existing_sections() -> None:
    sections = _design_sections()
    assert {"Parts", "Layers", "Formats", "Known pitfalls"} <= sections
    bad = {}
    for path in _repository_files():
        text = " ".join(path.read_text(errors="replace").split())
        missing = sorted({c for c in _CITATION.findall(text) if c not in sections})
        if missing:
            bad[str(path.relative_to(ROOT))] = missing
    assert not bad, f"citations of docs/design.md sections that do not exist: {bad}"


def test_relative_markdown_links_point_into_the_repository() -> None:
    broken = []
    for doc in _docs():
        for target in _link_targets(doc.read_text()):
            if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I) or target.startswith("#"):
                continue  # http(s), mailto, ... and anchors in the same page
            path = unquote(target.split("#", 1)[0])
            resolved = (ROOT / path.lstrip("/")) if path.startswith("/") else (doc.parent / path)
            resolved = resolved.resolve()
            if not resolved.is_relative_to(ROOT) or not resolved.exists():
                broken.append(f"{doc.relative_to(ROOT)}: {target}")
    assert not broken, f"links to files not in the repository: {broken}"


def test_readme_links_the_design() -> None:
    assert "docs/design.md" in _link_targets((ROOT / "README.md").read_text())


def test_link_parser() -> None:
    text = (
        "See [a](docs/a.md), ![fig](figures/f.png \"title\") and [b](http://x.org/y) [c](#anchor).\n"
        "`[not](a link)`\n```\n[nor](this.md)\n```\n[ref]: <other.md>\n"
    )
    assert _link_targets(text) == ["docs/a.md", "figures/f.png", "http://x.org/y", "#anchor", "other.md"]
