"""Typed config of the generator's command line (``python -m datasets.synthetic``)."""

from __future__ import annotations

from dataclasses import dataclass, field

from core.config import require
from datasets.synthetic.config import GreenhouseConfig, SegmentationDatasetConfig, SequenceConfig

MODES = ("segmentation", "sequence", "truth", "preview")
DEFAULT_OUT = {"segmentation": "data/synthetic/segmentation", "sequence": "data/synthetic/sequences",
               "truth": "data/synthetic/truth", "preview": "outputs/synthetic/preview.png"}


@dataclass
class SyntheticCLIConfig:
    """``mode`` picks the output; ``out_dir`` null = the default folder of that mode."""

    mode: str = "segmentation"
    out_dir: str | None = None
    dataset: SegmentationDatasetConfig = field(default_factory=SegmentationDatasetConfig)
    sequence: SequenceConfig = field(default_factory=SequenceConfig)
    truth: GreenhouseConfig = field(default_factory=GreenhouseConfig)  # also the preview's greenhouse
    truth_resolutions: list[float] = field(default_factory=lambda: [0.05])

    def __post_init__(self) -> None:
        require(self.mode in MODES, "mode", f"must be one of {MODES}")
        require(all(r > 0 for r in self.truth_resolutions), "truth_resolutions", "must be positive")

    @property
    def output(self) -> str:
        return self.out_dir or DEFAULT_OUT[self.mode]
