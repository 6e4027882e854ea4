# python -m demo (make demo): the whole pipeline on the digital twin, with a report.
# Stages: data -> train (experiment=quick) -> evaluate -> export (robot bundle) -> map an unseen
# greenhouse with the bundle (ONNX Runtime) -> clean the built map (python -m planning.cleanup,
# every edit kept as a layer) -> plan the paper's task with SC-A* and the paper's robot -> report.md.
# The map is built on poses ORB-SLAM3 estimates, as a user without true poses would; the same
# survey mapped on its TRUE poses is shown beside it as a reference row only, never planned on.
defaults:
  - demo_schema
  - _self_
  - override hydra/job_logging: stdout
  - override hydra/callbacks: no_partial_output   # core/cli.py: a bad input leaves no output

out_dir: outputs/demo
data_dir: data/demo
survey_seed: 101          # an unseen greenhouse (the training set uses seeds 0..4)
survey_hall_width: 28.0   # m; the task works bed 15, so at least ~24 m
survey_end_x: 24.5        # m driven along the paved path
survey_fps: 10.0          # frames per second of the 0.5 m/s drive; at 5 ORB-SLAM3 lost the way back in half the runs (docs/experiments/2026-12-16-survey-loop.md)
train_overrides: [experiment=quick]
evaluate_overrides: [profile.repeats=5]
map_overrides: [fusion.max_depth=5.0]   # the paper's working range (crops and ground 0.8-5 m away)
cleanup_overrides: [close_furrow_breaks_m=null]   # no break closing on the cleaned map: the map alone leads the robot into its furrows; the fallback map closes them for a bed it blocks (docs/experiments/2026-12-25-fallback-breaks.md)
plan_overrides: []
task: conf/tasks/paper_system_test.yaml
poses: orbslam3            # of the map: orbslam3 (odometry without pyorbslam3) | odometry | given (the TRUE poses)
reference_map: true        # also map on the true poses, as a reference row in the report
skip_existing: false
live_view: true            # map and plan with viewer=rerun, merged into <out_dir>/live.rrd (open: rerun outputs/demo/live.rrd)

hydra:
  run:
    dir: ${out_dir}
  output_subdir: null
  job:
    chdir: false
