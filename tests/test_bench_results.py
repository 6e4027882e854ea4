import json

from benchmarks.common import machine_info
from benchmarks.results import render_results


def test_results_page_renders_every_part_and_scaling(tmp_path):
    machine = machine_info()
    for part, title in [("planning", "Planning"), ("mapping", "Mapping")]:
        (tmp_path / f"{part}.json").write_text(json.dumps({
            "part": part, "title": title, "machine": machine,
            "table": [{"measure": "time per leg", "ours": 0.0123, "reference": 1.5,
                       "reference_name": "literal", "ratio": 122.0, "unit": "s", "goal": "< 0.05 s"}],
            "scaling": [{"work": "56 m x 33 m", "measure": "time", "value": 0.02, "unit": "s"}],
        }))
    page = render_results(tmp_path)
    # pipeline order: mapping before planning
    assert page.index("## Mapping") < page.index("## Planning")
    assert "| time per leg | 0.0123 | s | 1.50 | literal | 122.0 | < 0.05 s | - |" in page
    assert "## How cost grows with the work" in page
    assert machine["cpu"] in page


def test_results_page_without_results(tmp_path):
    assert "No results yet" in render_results(tmp_path)
