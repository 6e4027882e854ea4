"""Plan a greenhouse task on a semantic grid map (docs/planning.md).

    python -m planning                                       # paper's task on the twin greenhouse
    python -m planning map=../shared/data/paper_grid_maps/grid_map_small.csv \
        task=conf/tasks/grid_map_small.yaml robot.length_m=0.3 robot.track_width_m=0.03
    python -m planning twin.hall_width=40 twin.seed=2 twin.growth_stage=7

Writes plan.csv, plan.json, plan.png and the planner comparison into outputs/plan/.
"""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig

from core.config import ConfigError, to_typed
from planning.config import PlanConfig
from planning.pipeline import comparison_table, run
from planning.task import TaskError


@hydra.main(version_base="1.3", config_path="../conf", config_name="plan")
def main(cfg: DictConfig) -> None:
    try:
        result = run(to_typed(cfg, PlanConfig))
    except (ConfigError, TaskError, FileNotFoundError, ValueError) as err:
        sys.exit(f"python -m planning: {err}")
    except KeyError as err:  # a task names a bed the map does not show
        sys.exit(f"python -m planning: {err.args[0]}")
    print(comparison_table(result.outcomes), end="")
    print(f"python -m planning: wrote {result.out_dir}")


if __name__ == "__main__":
    main()
