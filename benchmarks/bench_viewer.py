"""Live view (``viewer=rerun``, issue 17): what the logging costs a mapping run per keyframe.

    python -m benchmarks.bench_viewer

The first ``FRAMES`` frames of the default survey (the twin's 640x480 drive, rendered on first
use), semantics from its label images, its given poses, mapped by ``mapping.pipeline.run`` with
``viewer=none`` and with ``viewer=rerun`` (to a recording, the default options), in turns,
``REPEATS`` times each. Per keyframe: the frame loop's stages (poses, semantics, fusion and,
with rerun, the logging), the logging alone; then the end's logging and the recording's size.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from benchmarks.common import write_result
from core.config import to_typed
from datasets.synthetic.survey import ensure_default_sequence
from mapping.config import DEFAULT_SEQUENCE, InferRGBDConfig
from mapping.pipeline import run

FRAMES, REPEATS = 160, 3
#: ms per 640x480 frame of SegFormer-B0, float32 on ONNX Runtime: 8.5 frames/s (RESULTS.md, the
#: segmentation section; another run), what a network's keyframe adds to the loop
NETWORK_MS = 1000 / 8.5
LOOP = ("poses", "semantics", "fusion", "viewer")


def one_run(sequence: Path, viewer: str, out: Path) -> dict:
    """One mapping run; its per-keyframe stage times and the recording's size."""
    cfg = {
        "input": {"sequence": str(sequence), "last": FRAMES - 1},
        "semantics": {"source": "labels"},
        "output": {"dir": str(out), "clouds": False},
        "viewer": viewer,
    }
    result = run(to_typed(cfg, InferRGBDConfig))
    t, kf = result.timings, result.metrics["keyframes"]
    recording = result.out_dir / "live.rrd"
    return {
        "keyframes": kf,
        "loop_ms": 1000 * sum(t.get(k, 0.0) for k in LOOP) / kf,
        "viewer_ms": 1000 * t.get("viewer", 0.0) / kf,
        "grid_ms": 1000 * t.get("viewer_grid", 0.0) / kf,
        "end_s": t.get("viewer_end", 0.0),
        "total_s": t["total"],
        "bytes": recording.stat().st_size if recording.is_file() else 0,
    }


def main() -> None:
    load = os.getloadavg()
    sequence = ensure_default_sequence(Path(DEFAULT_SEQUENCE))
    runs: dict[str, list[dict]] = {"none": [], "rerun": []}
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(REPEATS):
            for viewer in runs:
                runs[viewer].append(one_run(sequence, viewer, Path(tmp) / f"{viewer}_{k}"))
    after = os.getloadavg()

    def median(viewer: str, key: str) -> float:
        return float(np.median([r[key] for r in runs[viewer]]))

    kf = runs["rerun"][0]["keyframes"]
    none_ms, rerun_ms, viewer_ms = (
        median("none", "loop_ms"),
        median("rerun", "loop_ms"),
        median("rerun", "viewer_ms"),
    )
    table = [
        {
            "measure": "frame loop per keyframe (poses, semantics, fusion; and logging), viewer=rerun",
            "ours": rerun_ms,
            "unit": "ms",
            "reference": none_ms,
            "reference_name": "viewer=none, same frames, in turns",
            "ratio": none_ms / rerun_ms,
            "goal": "-",
            "note": f"{kf} keyframes of {FRAMES} 640x480 frames of survey_56m, label semantics, given poses; "
            f"median of {REPEATS} runs each",
        },
        {
            "measure": "logging per keyframe (image + labels at 1/4 size, 2000 points, trajectory, "
            "provisional map every 20 keyframes)",
            "ours": viewer_ms,
            "unit": "ms",
            "reference": none_ms,
            "reference_name": "the frame loop with viewer=none",
            "ratio": none_ms / viewer_ms,
            "goal": "-",
            "note": f"of which the provisional map {median('rerun', 'grid_ms'):.2f} ms; semantics here is "
            f"reading label images: beside SegFormer-B0's ~{NETWORK_MS:.0f} ms per frame on ONNX Runtime "
            f"(segmentation section) the logging adds {100 * viewer_ms / (none_ms + NETWORK_MS):.0f} %",
        },
        {
            "measure": "logging at the end (final map, trajectory, map-frame cloud, clears)",
            "ours": median("rerun", "end_s"),
            "unit": "s",
            "goal": "-",
            "note": f"whole run {median('rerun', 'total_s'):.1f} s with rerun, "
            f"{median('none', 'total_s'):.1f} s without",
        },
        {
            "measure": "recording size per keyframe",
            "ours": median("rerun", "bytes") / kf / 1e3,
            "unit": "kB",
            "goal": "-",
            "note": f"{median('rerun', 'bytes') / 1e6:.1f} MB for {kf} keyframes (JPEG images, the "
            "recording's own compression)",
        },
    ]
    notes = [
        f"Load average {load[0]:.1f} before and {after[0]:.1f} after (shared 2-core machine): the two "
        "viewers ran in turns on the same frames, so the ratio is the robust figure."
    ]
    path = write_result(
        "viewer",
        {
            "title": "Live view with rerun (viewer=rerun, issue 17)",
            "table": table,
            "notes": notes,
            "runs": runs,
        },
    )
    for row in table:
        print(f"{row['measure']}: {row['ours']:.3f} {row['unit']} (ref {row.get('reference')})")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
