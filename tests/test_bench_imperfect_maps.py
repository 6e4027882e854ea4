"""benchmarks/bench_imperfect_maps.py: why bed legs were not done, counted by kind; which beds a
built map is judged on."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from benchmarks.bench_imperfect_maps import BEDS, _common_beds, _undone, summarize, undone_cause
from core.classes import UNKNOWN
from core.gridmap import SemanticGridMap
from tests.test_planning import greenhouse_map

BLOCKED = (
    "goal invalid: bed 3 (rows at +0.7 deg, furrows 1.31-1.47 m apart, track gauge 1.25 m): driving "
    "along its rows the robot reaches only y = 6.86 m (the bed ends at 9.50 m; asked: within 0.5 m); "
    "next, centred at (3.61, 6.51): track on planting_bed (1 cell)"
)


def _leg(name: str, found: bool, reason: str | None = None, error: str = "") -> SimpleNamespace:
    return SimpleNamespace(leg=SimpleNamespace(name=name, error=error),
                           result=SimpleNamespace(found=found, waypoints=[], reason=reason))


def test_causes_name_what_blocked_the_first_state_or_the_searchs_verdict() -> None:
    assert undone_cause(BLOCKED) == "track on planting_bed"
    on_background = BLOCKED.replace("track on planting_bed", "track on background")
    assert undone_cause(on_background) == "track on background"
    assert undone_cause("to the exit: unreachable: the search visited all 208 states") == "unreachable"
    assert undone_cause("something new") == "other"


def test_undone_legs_are_the_possible_ones_not_done_with_their_reasons() -> None:
    outcome = SimpleNamespace(legs=[
        _leg("bed 3: up to the far end", False, "to the far end: unreachable: the search visited all"),
        _leg("bed 3: back to the path", True),  # not done: the way up was not
        _leg("bed 8", False, error=BLOCKED),  # its goals could not be placed
        _leg("bed 13: up to the far end", False, "unreachable"),
    ])
    possible = {"bed 3: up to the far end": True, "bed 3: back to the path": True,
                "bed 8: up to the far end": True, "bed 13: up to the far end": False}
    undone = _undone(outcome, possible)
    assert [u["leg"] for u in undone] == ["bed 3: up to the far end", "bed 3: back to the path",
                                          "bed 8: up to the far end"]
    assert [u["cause"] for u in undone] == ["unreachable", "its way up was not done", "track on planting_bed"]
    assert undone[2]["reason"] == BLOCKED
    assert [u["cause"] for u in _undone(None, possible)] == ["no legs (no layout or task on the map)"] * 3
    row = {"variant": "v", "possible": 3, "done": 1, "clean": 1, "completed": 1, "violations": [0],
           "search_ms": [1.0], "undone": undone}
    causes = summarize([row, dict(row)], "v")["undone_causes"]
    assert causes == {"unreachable": 2, "its way up was not done": 2, "track on planting_bed": 2}


def test_a_built_map_is_judged_on_every_bed_both_layouts_number() -> None:
    three, four = greenhouse_map(beds=3), greenhouse_map(beds=4)
    assert _common_beds(three, three) == (1, 2, 3)
    assert _common_beds(three, four) == (1, 2, 3)  # the truth's fourth bed was not surveyed
    blank = SemanticGridMap(np.full(three.shape, UNKNOWN, np.int8), three.resolution)
    assert _common_beds(blank, three) == BEDS  # no layout on the built map: the fixed beds
