import json

from benchmarks.results import render_results
from core.machine import machine_info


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


def test_one_benchmark_rewrites_only_its_own_section(tmp_path):
    machine = machine_info()

    def write(part, title, value):
        (tmp_path / f"{part}.json").write_text(json.dumps({
            "part": part, "title": title, "machine": machine,
            "table": [{"measure": "time per leg", "ours": value, "unit": "s"}],
            "scaling": [{"work": f"{title} work", "measure": "time", "value": value, "unit": "s"}],
        }))

    write("mapping", "Mapping", 0.5)
    write("planning", "Planning", 0.25)
    before = render_results(tmp_path)
    (tmp_path / "mapping.json").unlink()  # measured elsewhere: its section must survive as it was
    write("planning", "Planning", 0.125)
    after = render_results(tmp_path, previous=before)
    mapping = before[before.index("## Mapping"):before.index("## Planning")]
    assert mapping in after and after.index("## Mapping") < after.index("## Planning")
    assert "| time per leg | 0.125 | s |" in after and "| time per leg | 0.25 | s |" not in after
    assert after.count("## Planning") == 1 and after.count("## How cost grows") == 1
    assert "| Mapping | Mapping work | time | 0.5 | s |" in after
    assert "| Planning | Planning work | time | 0.125 | s |" in after
    assert "| Planning | Planning work | time | 0.25 | s |" not in after


def test_machine_line_says_when_the_machine_was_busy() -> None:
    from core.machine import machine_line

    info = {"cpu": "CPU", "cores": 2, "memory_gib": 8.0, "gpu": None}
    assert machine_line(info) == "CPU (2 cores, 8.0 GiB), no GPU"  # results written before the load was kept
    assert machine_line({**info, "load_average_1min": 0.4}).endswith("load average 0.4 when written")
    assert machine_line({**info, "load_average_1min": 3.4}).endswith(
        "load average 3.4 when written (busy: by the benchmark itself or by other jobs)"
    )


def test_training_rows_say_what_the_time_budget_did() -> None:
    """A run cut by ``schedule.time_budget_min`` says how far it got; one the budget did not
    shorten says so; a run without a budget adds nothing."""
    from benchmarks.bench_training import _budget_note

    budget = {"minutes": 12.0, "iterations": 1200, "max_iters": 1600, "decided_at_step": 1000,
              "seconds_per_step": 0.5896, "seconds_per_validation": 2.954}
    assert _budget_note(budget) == (
        "; time budget 12 min: ran 1200 of 1600 iterations (0.59 s per step when last fitted, at step 1000)"
    )
    assert "cut nothing" in _budget_note({**budget, "iterations": 1600})
    assert _budget_note(None) == ""
