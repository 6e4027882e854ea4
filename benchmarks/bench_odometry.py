"""Odometry benchmark (issue 12): the built-in RGB-D odometry's loop closure against the same
odometry without it, on the same frames in the same run.

Variants: no loop closure (the reference); loops near the estimated pose only
(``loop_place_candidates=0``); near loops and place recognition (the loop-closure defaults,
``mapping/places.py``). Sequences: the twin's default survey (``survey_56m``, rendered on first
use; its revisit drives its first 3 m again), the demo's survey when ``make demo`` has rendered it
(``data/demo/sequences/demo_survey``), and 7-Scenes redkitchen from ``../shared/data`` when
present. ATE after rigid alignment against each sequence's own poses (the twin's true poses,
7-Scenes' KinectFusion poses); CPU seconds over both cores (Open3D runs threaded).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from benchmarks.common import DEMO_SURVEY, SHARED, write_result
from mapping.odometry import track_sequence

SURVEY = Path("data/synthetic/sequences/survey_56m")
VARIANTS = (
    ("no loop closure", {"loop_closure": False}),
    ("near loops only", {"loop_closure": True, "loop_place_candidates": 0}),
    ("near loops + place recognition", {"loop_closure": True}),
)


def sequences() -> list[tuple[str, Path, dict]]:
    """(name, folder, tracking options) of every sequence present; renders the default survey."""
    from datasets.synthetic.survey import ensure_default_sequence

    found = [("twin survey_56m", ensure_default_sequence(SURVEY), {"term": "color"})]
    demo = DEMO_SURVEY
    if demo.is_dir():
        found.append(("twin demo survey", demo, {"term": "color"}))
    kitchen = SHARED / "sevenscenes_redkitchen"
    if kitchen.is_dir():
        found.append(("7-Scenes redkitchen", kitchen, {}))
    return found


def main() -> None:
    load = os.getloadavg()
    table, runs = [], []
    for name, folder, options in sequences():
        reference = None
        for variant, extra in VARIANTS:
            start = time.strftime("%H:%M:%S")
            run = track_sequence(str(folder), **options, **extra)
            run.update(name=name, variant=variant, started=start)
            runs.append(run)
            if reference is None:
                reference = run
            table.append(
                {
                    "measure": f"{name}, {variant}: ATE",
                    "ours": 100 * run["ate_final_m"],
                    "unit": "cm",
                    "reference": 100 * reference["ate_final_m"],
                    "reference_name": "no loop closure",
                    "ratio": reference["ate_final_m"] / run["ate_final_m"],
                    "goal": "<= 10 cm" if name.startswith("twin") else "-",
                    "note": f"{run['frames']} frames, {run['keyframes']} keyframes, {run['failures']} "
                    f"tracking fallbacks; loops kept {run['loops_kept']} of {run['loop_candidates']} "
                    f"tried; {run['cpu_s']:.0f} s CPU ({reference['cpu_s']:.0f} s without loops)",
                }
            )
            print(table[-1]["measure"], table[-1]["ours"], flush=True)
    notes = [
        f"Load average at the start: {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}.",
        "ATE after rigid alignment against the sequence's own poses (the twin's TRUE poses; 7-Scenes' "
        "KinectFusion poses); the odometry itself never sees them.",
        "ratio: ATE without loop closure / ATE of the variant; above 1, the loops help.",
        "Twin sequences tracked with the photometric term (`rgbd=synthetic`), 7-Scenes with the default "
        "hybrid term.",
    ]
    path = write_result(
        "odometry",
        {"title": "Built-in odometry: loop closure (issue 12)", "table": table, "notes": notes, "runs": runs},
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
