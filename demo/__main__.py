"""``python -m demo`` (``make demo``): the whole pipeline on the digital twin, with a report.

Generates the data, trains SegFormer-B0 with ``experiment=quick``, evaluates it, exports the
robot bundle, maps an unseen synthetic greenhouse with the bundle on ONNX Runtime, plans the
paper's task (entrance, bed 5, bed 15, exit) with SC-A* on the map it built, and writes
``outputs/demo/report.md``. Options: conf/demo.yaml (e.g. ``python -m demo skip_existing=true``
to rebuild only what is missing).
"""

from __future__ import annotations

import logging
import sys

import hydra
from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig

from core.config import CONF_DIR, ConfigError, to_typed
from demo.config import DemoConfig
from demo.pipeline import CRITICAL, ESTIMATED, run_demo
from demo.report import build_report

ConfigStore.instance().store(name="demo_schema", node=DemoConfig)
log = logging.getLogger("demo")


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="demo")
def main(cfg: DictConfig) -> None:
    try:
        layout, failed = run_demo(to_typed(cfg, DemoConfig))
    except ConfigError as err:
        sys.exit(f"demo: {err}")
    if any(stage in CRITICAL for stage in failed):
        sys.exit("demo: " + "; ".join(failed.values()))
    report = build_report(layout, failed)
    log.info("report: %s", report)
    for stage in ESTIMATED:  # reported in the report, not a failure of the demo
        if stage in failed:
            log.warning("demo: on estimated poses, %s", failed[stage])
    failed = {k: v for k, v in failed.items() if k not in ESTIMATED}
    if failed:
        sys.exit("demo: report written, but " + "; ".join(failed.values()))


if __name__ == "__main__":
    main()
