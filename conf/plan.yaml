# python -m planning [key=value ...]   (docs/planning.md)
# No arguments: the paper's system test (entrance, bed 5, bed 15, exit) on the twin's 56 m
# greenhouse, planned by SC-A*, A* and RRT, with the paper's robot (conf/robot/paper.yaml).
# The planner plans on the map as given; repairs of a built map are their own step
# (python -m planning.cleanup), whose layer plan.png draws.
defaults:
  - robot: paper
  - _self_
  - override hydra/job_logging: stdout
  - override hydra/callbacks: no_partial_output   # core/cli.py: a bad input leaves no output

map: twin                   # or a map file: STEM.yaml, the authors' .csv, a MovingAI .map
map_resolution: 1.0         # cell size of a MovingAI .map
fallback_map: auto          # auto: the cleanup's row-fitted fallback/grid_map.yaml beside map, if any; a bed SC-A* cannot work on map is planned there (null = never; or a map file)
twin: {seed: 0, hall_width: 56.0, growth_stage: 21, resolution: 0.05}   # map=twin: the twin's seed, hall width (m), growth stage (days), raster cell (m)
task: conf/tasks/paper_system_test.yaml   # task file (docs/design.md, "Formats: planning task")
planners: [sc_astar, astar, rrt]   # the first one writes plan.*; all go into comparison.*

# per metre forward, reverse factor, per 45 deg turn, per track cell on a furrow's edge per state
# entered (0 = the paper's cost model; 1 measured: tracks keep off furrow edges a map puts a cell wrong)
costs: {step: 1.0, reverse: 1.0, turn: 0.2, edge: 1.0}

search:
  check_turn_sweep: true    # the swept area of a turn in place must satisfy Theta too
  turn_zone: [paved_path]   # turn only with the centre on these classes (null = wherever Theta allows)
  max_expansions: 50000000  # per leg; beyond it the leg is budget_exhausted
  time_budget_s: 30.0       # s per leg, likewise
  prune_dead_ends: true     # exact: skip moves into runs where the robot can never turn (beds); unused with shifts
  landmarks: 2              # exact lower bounds from distances to 2 landmarks added to the heuristic (0 = off)
  lateral_shift_cells: 0    # shift one cell sideways over this many cells to follow a drifting furrow (0 = off)
  bed_motion: row           # row: work a bed along its fitted rows at their angle; lattice: on the 8 headings

baselines:
  inflation_m: null         # square inflation of background/unknown; null = the inscribed radius min(L, W) / 2
  centre_classes: [planting_bed, furrow, paved_path]   # classes the A* / RRT centre may be on
  corner_cutting: false     # A*: diagonal moves past a blocked corner cell
  rrt_seed: 0
  rrt_step_m: 0.25          # RRT extension step
  rrt_goal_bias: 0.1        # share of samples drawn at the goal
  rrt_goal_tolerance_m: 0.5 # a node this close to the goal reaches it
  rrt_max_iterations: 20000

bed_end_tolerance_m: 0.5    # working a bed must reach this close to its far end
footprint_every_m: null     # robot drawn every this many metres in plan.png (null = map size / 12)
output_dir: outputs/plan    # plan.*, comparison.* (docs/design.md, "Formats: plan.json and plan.csv")
viewer: none                # none | rerun: the map and every planner's path to rerun (docs/planning.md)
rerun: {recording: null, spawn: false, connect: null}   # null recording = <output_dir>/live.rrd unless spawn or connect (conf/infer_rgbd.yaml)

hydra:
  run:
    dir: outputs/plan
  output_subdir: null
  job:
    chdir: false
