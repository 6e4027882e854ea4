"""``python -m demo`` (``make demo``): the whole pipeline on the digital twin, with a report.

Generates the data, trains SegFormer-B0 with ``experiment=quick``, evaluates it, exports the
robot bundle, maps an unseen synthetic greenhouse with the bundle on ONNX Runtime and poses
estimated by ORB-SLAM3 (the true-pose map beside it as a reference row only), plans the
paper's task (entrance, bed 5, bed 15, exit) with SC-A* on the map it built, and writes
``outputs/demo/report.md``. Options: conf/demo.yaml (e.g. ``python -m demo skip_existing=true``
to rebuild only what is missing).
"""

from __future__ import annotations

import logging

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig

from core.cli import NOT_DONE, fail, hydra_main
from core.config import to_typed
from demo.config import DemoConfig
from demo.pipeline import CRITICAL, run_demo
from demo.report import build_report

ConfigStore.instance().store(name="demo_schema", node=DemoConfig)
log = logging.getLogger("demo")


@hydra_main("python -m demo", "demo")
def main(cfg: DictConfig) -> None:
    layout, failed = run_demo(to_typed(cfg, DemoConfig))
    if any(stage in CRITICAL for stage in failed):
        fail("python -m demo", "; ".join(failed.values()), NOT_DONE)
    report = build_report(layout, failed)
    log.info("report: %s", report)
    if failed:
        fail("python -m demo", "report written, but " + "; ".join(failed.values()), NOT_DONE)


if __name__ == "__main__":
    main()
