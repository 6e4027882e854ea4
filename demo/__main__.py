"""``python -m demo``: generate a small synthetic segmentation data set and one short sequence.

Uses a small 12 m x 10 m greenhouse so the demo takes seconds; the full-size defaults are
``python -m datasets.synthetic`` (see README.md).
"""

from __future__ import annotations

from pathlib import Path

from datasets.synthetic import GreenhouseConfig, SegmentationDatasetConfig, SequenceConfig
from datasets.synthetic.generate import generate_segmentation_dataset, generate_sequence

OUT = Path("data/demo")


def synthetic_demo(out: Path = OUT) -> tuple[Path, Path]:
    """A 2-greenhouse x 5-stage segmentation set (30 images) and a 40-frame drive, both in small halls."""
    dataset = SegmentationDatasetConfig(greenhouses=2, hall_widths=[12.0, 10.0], hall_length=10.0,
                                        views_per_condition=1)
    seg = generate_segmentation_dataset(dataset, out / "segmentation")
    sequence = SequenceConfig(name="greenhouse_12m", frames=40,
                              greenhouse=GreenhouseConfig(seed=7, hall_width=12.0, hall_length=10.0,
                                                          pole_spacing=6.0, growth_stage=21))
    seq = generate_sequence(sequence, out / "sequences")
    return seg, seq


def main() -> None:
    seg, seq = synthetic_demo()
    print(f"synthetic segmentation data set: {seg} (images/, labels/, splits.csv)")
    print(f"synthetic RGB-D sequence:        {seq} (TUM layout, labels/, scene.json, gt_map.*)")


if __name__ == "__main__":
    main()
