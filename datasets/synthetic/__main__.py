"""Generate synthetic data: ``python -m datasets.synthetic [mode=...] [key=value ...]``.

Examples::

    python -m datasets.synthetic                                   # segmentation data set
    python -m datasets.synthetic mode=sequence sequence.frames=120 # one RGB-D sequence
    python -m datasets.synthetic mode=truth truth.hall_width=40 truth.growth_stage=14 out_dir=data/gh40
    python -m datasets.synthetic mode=preview                      # contact sheet PNG
"""

from __future__ import annotations

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig

from core.cli import hydra_main
from core.config import to_typed
from datasets.synthetic.cli import SyntheticCLIConfig
from datasets.synthetic.generate import (
    generate_preview,
    generate_segmentation_dataset,
    generate_sequence,
    generate_truth,
)

ConfigStore.instance().store(name="synthetic_schema", node=SyntheticCLIConfig)


@hydra_main("python -m datasets.synthetic", "synthetic")
def main(raw: DictConfig) -> None:
    cfg = to_typed(raw, SyntheticCLIConfig)
    if cfg.mode == "segmentation":
        out = generate_segmentation_dataset(cfg.dataset, cfg.output)
    elif cfg.mode == "sequence":
        out = generate_sequence(cfg.sequence, cfg.output)
    elif cfg.mode == "truth":
        out = generate_truth(cfg.truth, cfg.output, cfg.truth_resolutions)
    else:
        out = generate_preview(cfg.truth, cfg.output)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
