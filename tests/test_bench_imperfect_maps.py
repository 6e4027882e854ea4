"""benchmarks/bench_imperfect_maps.py: why bed legs were not done, counted by kind; which beds a
built map is judged on, and in which frame; the lateral room the truth leaves each bed, and the
shares by room."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from benchmarks.bench_imperfect_maps import (
    BEDS,
    _common_beds,
    _undone,
    built_map,
    by_room,
    lateral_room,
    room_bin,
    summarize,
    undone_cause,
)
from core.classes import UNKNOWN
from core.gridmap import SemanticGridMap
from core.io import write_json
from tests.test_planning import BED, greenhouse_map
from tests.test_planning_rows import ROBOT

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


def test_a_built_map_in_a_turned_frame_is_judged_on_the_truths_own_cells(tmp_path) -> None:
    truth = greenhouse_map(beds=3)
    sequence, out = tmp_path / "sequence", tmp_path / "map"
    truth.save(sequence / "gt_map.yaml")
    write_json(sequence / "scene.json", {"entrance": [0.3, 0.2], "exit": [100.0, 0.2]})
    SemanticGridMap(truth.classes, truth.resolution, metadata={"sequence": str(sequence)}).save(
        out / "grid_map.yaml")
    # estimated poses: the input frame is the world turned by 0.5 degrees, the map frame the input's
    a = np.radians(0.5)
    world_from_input = np.eye(4)
    world_from_input[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    write_json(out / "metrics.json", {"trajectory": {"frame_alignment": world_from_input.tolist()}})
    write_json(out / "alignment.json", {"map_from_input": np.eye(4).tolist()})
    m = built_map(out)
    assert np.allclose(m.truth_from_map, world_from_input)
    assert m.truth.resolution == truth.resolution and m.truth.origin == truth.origin
    known = m.truth.classes != UNKNOWN
    own = truth.classes[: m.truth.shape[0], : m.truth.shape[1]]
    assert np.array_equal(m.truth.classes[known], own[known])
    # the entrance as given in the world; the exit where the map ends along x, in both frames
    assert m.truth_scene["entrance"] == pytest.approx([0.3, 0.2])
    x1 = truth.extent[1]
    assert m.scene["exit"][0] == pytest.approx(x1)
    ex, ey = m.truth_scene["exit"]
    assert (ex, ey) == pytest.approx((x1 * np.cos(a) - m.scene["exit"][1] * np.sin(a),
                                      x1 * np.sin(a) + m.scene["exit"][1] * np.cos(a)))


def test_lateral_room_counts_the_sideways_shifts_the_truth_allows() -> None:
    # 0.1 m cells, 3-cell furrows (columns 0-2, 8-10, 16-18, 24-26), 1-cell tracks 8 cells apart:
    # each track may stand on any of its furrow's 3 cells, so the drive may be shifted by 3 cells
    grid = greenhouse_map(beds=3, bed_cells=5, furrow_cells=3, bed_rows=30)
    assert lateral_room(grid, ROBOT, (1, 2, 3)) == pytest.approx({1: 3.0, 2: 3.0, 3: 3.0}, abs=0.1)
    narrowed = grid.classes.copy()
    narrowed[13:, 16] = BED  # the furrow between beds 2 and 3 is 2 cells wide
    room = lateral_room(SemanticGridMap(narrowed, grid.resolution), ROBOT, (2, 3))
    assert room == pytest.approx({2: 2.0, 3: 2.0}, abs=0.1)
    blocked = grid.classes.copy()
    blocked[30, 16:19] = BED  # a break across that furrow: no straight drive up beds 2 or 3
    room = lateral_room(SemanticGridMap(blocked, grid.resolution), ROBOT, (1, 2, 3))
    assert room[1] == pytest.approx(3.0, abs=0.1) and room[2] == room[3] == 0.0
    assert [room_bin(v) for v in (0.0, 0.99, 1.0, 2.0, None)] == ["< 1 cell", "< 1 cell", "1-2 cells",
                                                                  ">= 2 cells", "not found"]


def test_shares_by_room_count_possible_done_and_clean_legs_per_bin() -> None:
    legs = {"bed 1: up": {"possible": True, "done": True, "violations": 0, "room_cells": 3.0},
            "bed 1: back": {"possible": True, "done": True, "violations": 2, "room_cells": 3.0},
            "bed 2: up": {"possible": True, "done": False, "violations": None, "room_cells": 0.5},
            "bed 3: up": {"possible": False, "done": True, "violations": 4, "room_cells": 0.0}}
    rooms = by_room([{"variant": "v", "legs": legs}, {"variant": "w", "legs": {}}], "v")
    assert rooms == {">= 2 cells": {"possible": 2, "done": 2, "completed": 2, "clean": 1,
                                    "done_share": 1.0, "clean_share": 0.5},
                     "< 1 cell": {"possible": 1, "done": 0, "completed": 1, "clean": 0,
                                  "done_share": 0.0, "clean_share": 0.0}}
