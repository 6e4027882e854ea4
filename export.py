"""Export a trained checkpoint: verified ONNX + TorchScript and the robot bundle (docs/evaluation.md).

    python export.py                                   # latest checkpoint of outputs/train/segformer_b0
    python export.py checkpoint=path/to/checkpoints/best bundle_dir=/tmp/bundle
"""

from __future__ import annotations

from omegaconf import DictConfig

from core.cli import NOT_DONE, fail, hydra_main
from core.config import to_typed
from deploy.formats import ExportVerificationError
from deploy.pipeline import ExportConfig, run_export


@hydra_main("export.py", "export")
def main(cfg: DictConfig) -> None:
    typed = to_typed(cfg, ExportConfig)
    try:
        run_export(typed)
    except ExportVerificationError as err:  # the export does not match the network: not shipped
        fail("export.py", err, NOT_DONE)


if __name__ == "__main__":
    main()
