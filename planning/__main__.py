"""Plan a greenhouse task on a semantic grid map (docs/planning.md).

    python -m planning                                       # paper's task on the twin greenhouse
    python -m planning map=../shared/data/paper_grid_maps/grid_map_small.csv \
        task=conf/tasks/grid_map_small.yaml robot=grid_map_small
    python -m planning twin.hall_width=40 twin.seed=2 twin.growth_stage=7

Writes plan.csv, plan.json, plan.png and the planner comparison into outputs/plan/. Exits 1
when the first planner (SC-A*) leaves a leg of the task undone, after writing them.
"""

from __future__ import annotations

from collections.abc import Callable

from omegaconf import DictConfig

from core.cli import NOT_DONE, fail, hydra_main
from core.config import to_typed
from core.gridmap import SemanticGridMap
from planning.config import PlanConfig
from planning.greenhouse import BedNotFoundError
from planning.pipeline import comparison_table, run


def twin_source(cfg: PlanConfig) -> Callable[[], tuple[SemanticGridMap, dict]]:
    """``map=twin``: the digital twin's true raster and scene, the data source this entry point
    passes to planning (which reads map files only)."""

    def load() -> tuple[SemanticGridMap, dict]:
        from datasets.synthetic import build_greenhouse
        from datasets.synthetic.config import GreenhouseConfig

        t = cfg.twin
        greenhouse = GreenhouseConfig(seed=t.seed, hall_width=t.hall_width, growth_stage=t.growth_stage)
        gh = build_greenhouse(greenhouse)
        return gh.true_raster(t.resolution), gh.scene_dict()

    return load


@hydra_main("python -m planning", "plan", BedNotFoundError)  # TaskError, ConfigError: ValueErrors
def main(cfg: DictConfig) -> None:
    typed = to_typed(cfg, PlanConfig)
    result = run(typed, {"twin": twin_source(typed)})
    r = result.robot
    print(f"robot {r.length_m:.2f} x {r.width_m:.2f} m, tracks {r.track_width_m:.2f} m ({result.robot_note})")
    print(comparison_table(result.outcomes), end="")
    first = result.outcomes[0]  # the other planners' reasons are in their plan.json
    undone = [leg for leg in first.legs if leg.result.status != "ok"]
    for leg in first.legs:
        if leg.on_fallback:  # the cleaned map blocked its bed (docs/planning.md, "Map cleanup")
            print(f"{first.planner}, {leg.leg.name}: {leg.result.status} on the fallback map")
    for leg in undone:
        print(f"{first.planner}, {leg.leg.name}: {leg.result.reason}")
    print(f"python -m planning: wrote {result.out_dir}")
    if undone:  # the outputs are written, but the task is not done: say so in the exit status
        leg = undone[0]
        fail("python -m planning", f"{first.planner} completed {len(first.legs) - len(undone)} of "
             f"{len(first.legs)} legs; the first left undone: {leg.leg.name}: {leg.result.reason}", NOT_DONE)


if __name__ == "__main__":
    main()
