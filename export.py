"""Export a trained checkpoint: verified ONNX + TorchScript and the robot bundle (docs/evaluation.md).

    python export.py                                   # latest checkpoint of outputs/train/segformer_b0
    python export.py checkpoint=path/to/checkpoints/best bundle_dir=/tmp/bundle
"""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig

from core.config import CONF_DIR, ConfigError, to_typed
from deploy.formats import ExportVerificationError
from deploy.pipeline import ExportConfig, run_export


@hydra.main(config_path=CONF_DIR, config_name="export", version_base="1.3")
def main(cfg: DictConfig) -> None:
    try:
        run_export(to_typed(cfg, ExportConfig))
    except (ConfigError, FileNotFoundError, ExportVerificationError) as err:
        sys.exit(f"export.py: {err}")


if __name__ == "__main__":
    main()
