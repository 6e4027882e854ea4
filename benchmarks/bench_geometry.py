"""Furrows and poles from geometry: the same maps with ``raster.geometry`` on and off.

Each run is ``infer_rgbd.py`` (``mapping.pipeline.run``) on a twin sequence with the sequence's
TRUE poses (``poses.source=given``), so the difference between the two rows of a pair is the
rasterization alone. Semantics come from:

- the demo's quick model (``outputs/demo/export/bundle``, written by ``make demo``);
- the default model (the latest checkpoint of ``outputs/train/segformer_b0``), when trained;
- the twin's ground-truth labels (a reference a user does not have).

Sequences: the demo's survey (``data/demo/sequences/demo_survey``), the default 56 m survey,
and the twin's hard cases under ``data/synthetic/sequences/cases/`` (flat beds, wet furrows,
overhanging plants, a sloped floor) when rendered (``python -m datasets.synthetic.survey cases``).
Reported per run: map mIoU and furrow IoU against the true raster, bed / furrow width MRE and
pole spacing MRE (section 3.2), and the geometry's conversion time.

    .venv/bin/python -m benchmarks.bench_geometry            # everything available
    .venv/bin/python -m benchmarks.bench_geometry --quick    # the demo survey, quick model only
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from benchmarks.common import DEMO_SURVEY, QUICK_BUNDLE, RESULTS_DIR, write_result
from core.io import read_json
from mapping.config import InferRGBDConfig
from mapping.pipeline import run as map_sequence
from mapping.semantics import default_checkpoint

SURVEY_56M = Path("data/synthetic/sequences/survey_56m")
CASES = Path("data/synthetic/sequences/cases")
OUT = RESULTS_DIR / "geometry"


@dataclass(frozen=True)
class Semantics:
    """One semantics source of the comparison."""

    name: str
    source: str
    path: str | None = None


def available_semantics(quick: bool) -> list[Semantics]:
    """The quick model if the demo exported it, the default model if trained, and the labels."""
    out = []
    if (QUICK_BUNDLE / "model.onnx").is_file():
        out.append(Semantics("quick model", "bundle", str(QUICK_BUNDLE)))
    if quick:
        return out
    checkpoint = default_checkpoint()
    if checkpoint is not None:
        out.append(Semantics("default model", "checkpoint", str(checkpoint)))
    out.append(Semantics("true labels", "labels"))
    return out


def available_sequences(quick: bool) -> list[Path]:
    seqs = [p for p in (DEMO_SURVEY, SURVEY_56M) if (p / "rgb.txt").is_file()]
    if quick:
        return seqs[:1]
    if CASES.is_dir():
        seqs += sorted(p for p in CASES.iterdir() if (p / "rgb.txt").is_file())
    return seqs


def map_config(sequence: Path, semantics: Semantics, geometry: bool) -> InferRGBDConfig:
    """The demo's mapping settings on ``sequence`` with the sequence's true poses."""
    cfg = InferRGBDConfig()
    cfg.input.sequence = str(sequence)
    cfg.poses.source = "given"
    cfg.semantics.source = semantics.source
    if semantics.source == "bundle":
        cfg.semantics.bundle = semantics.path
    elif semantics.source == "checkpoint":
        cfg.semantics.checkpoint = semantics.path
    cfg.fusion.max_depth = 5.0  # as the demo maps (conf/demo.yaml)
    cfg.raster.geometry = geometry
    cfg.output.clouds = False
    cfg.output.dir = str(OUT / f"{semantics.name.replace(' ', '_')}_geometry_{'on' if geometry else 'off'}")
    return cfg


def summarize(out_dir: Path) -> dict:
    """The figures of one mapping run from its metrics.json / timings.json."""
    metrics, timings = read_json(out_dir / "metrics.json"), read_json(out_dir / "timings.json")
    errors = metrics.get("measurements", {}).get("errors", {})

    def mre(key: str) -> float | None:
        return errors.get(key, {}).get("mre")

    return {
        "miou": metrics["map"]["miou"],
        "observed_m2": metrics["map"].get("observed_area_m2"),
        "furrow_iou": metrics["map"]["per_class"]["furrow"]["iou"],
        "bed_mre": mre("bed_width"),
        "furrow_mre": mre("furrow_width"),
        "pole_mre": mre("pole_spacing"),
        "geometry_s": timings.get("geometry"),
        "terrain_sums_s": timings.get("terrain_sums"),
        "geometry": metrics.get("geometry", {}),
    }


def _ratio(on: float | None, off: float | None) -> float | None:
    """How many times smaller the error is with geometry (errors: MRE, or 1 - IoU); None when
    either is missing or the error with geometry is nil (a ratio of rounding noise)."""
    if on is None or off is None or on < 1e-9:
        return None
    return off / on


def _miou_note(on: dict, off: dict) -> str | None:
    """The geometry's conversion time, the batch job's summing of the cloud into the ground's
    sums (the online mapper sums them as the frames come), and the area each map observes."""
    parts = []
    if on.get("geometry_s"):
        sums = f", summing the cloud {on['terrain_sums_s']:.2f} s" if on.get("terrain_sums_s") else ""
        parts.append(f"conversion {on['geometry_s']:.2f} s{sums}")
    if on.get("observed_m2") and off.get("observed_m2"):
        parts.append(f"observed {on['observed_m2']:.1f} m^2 (off: {off['observed_m2']:.1f} m^2)")
    return "; ".join(parts) or None


def table_rows(name: str, semantics: str, on: dict, off: dict) -> list[dict]:
    goals = {
        ("demo_survey", "quick model"): {"miou": ">= 0.90", "furrow_mre": "<= 0.05", "pole_mre": "<= 0.02"},
        ("survey_56m", "true labels"): {"miou": ">= 0.92", "furrow_mre": "<= 0.021"},
    }.get((name, semantics), {})
    if name not in (DEMO_SURVEY.name, SURVEY_56M.name):
        goals = {"miou": "on >= off - 0.01"}
    rows = []
    for key, label, is_error in (
        ("miou", "map mIoU", False),
        ("furrow_iou", "furrow IoU", False),
        ("furrow_mre", "furrow width MRE", True),
        ("bed_mre", "bed width MRE", True),
        ("pole_mre", "pole spacing MRE", True),
    ):
        a, b = on.get(key), off.get(key)
        if a is None and b is None:
            continue  # e.g. no two pole lines in view
        a, b = (None if v is None else round(v, 6) for v in (a, b))
        ratio = (
            _ratio(a, b) if is_error else _ratio(None if a is None else 1 - a, None if b is None else 1 - b)
        )
        rows.append(
            {
                "measure": f"{name}, {semantics}: {label}",
                "ours": a,
                "unit": "share",
                "reference": b,
                "reference_name": "geometry off",
                "ratio": ratio,
                "goal": goals.get(key),
                "note": _miou_note(on, off) if key == "miou" else None,
            }
        )
    return rows


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the demo survey with the quick model only")
    args = parser.parse_args(argv)
    semantics, sequences = available_semantics(args.quick), available_sequences(args.quick)
    if not semantics or not sequences:
        raise SystemExit("bench_geometry: nothing to map: run `make demo` first (quick model, demo survey)")
    runs, rows = [], []
    for seq in tqdm(sequences, desc="sequences", unit="seq"):
        for sem in semantics:
            figures = {}
            for geometry in (True, False):
                result = map_sequence(map_config(seq, sem, geometry))
                figures[geometry] = summarize(result.out_dir)
            runs.append(
                {"sequence": seq.name, "semantics": sem.name, "on": figures[True], "off": figures[False]}
            )
            rows += table_rows(seq.name, sem.name, figures[True], figures[False])
    missing = []
    if not args.quick and default_checkpoint() is None:
        missing.append(
            "The default model is not trained on this machine (no checkpoint under "
            "outputs/train/segformer_b0): its rows are missing; run `python train.py`, then this again."
        )
    notes = [
        "Every map is built with the sequence's TRUE poses (poses.source=given), so the two maps of a "
        "pair differ in the rasterization only; widths and mIoU are measured against the twin's true "
        "layout and raster.",
        "Semantics: the demo's quick model (outputs/demo/export/bundle), the default model when "
        "trained, and the twin's true labels (a reference no user has).",
        "ratio: error with geometry off / error with it on (1 - IoU for the IoUs); above 1, geometry helps.",
        "The IoUs count observed cells only. With geometry, cells only grazed by the rays count as "
        "unseen (raster.glimpse_share) and hidden furrow floors as furrow (raster.free_space), so the "
        "two maps observe different areas: the mIoU rows' notes give both.",
        *missing,
    ]
    title = "Furrows and poles from geometry (raster.geometry, issue 14)"
    write_result("geometry", {"title": title, "table": rows, "runs": runs, "notes": notes})


if __name__ == "__main__":
    main()
