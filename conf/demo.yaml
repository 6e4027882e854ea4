# python -m demo (make demo): the whole pipeline on the digital twin, with a report.
# Stages: data -> train (experiment=quick) -> evaluate -> export (robot bundle) -> map an unseen
# greenhouse with the bundle (ONNX Runtime) -> clean the built map (python -m planning.cleanup,
# every edit kept as a layer) -> plan the paper's task with SC-A* and the paper's robot -> report.md.
# The main map uses the survey's TRUE poses; the same survey is mapped, cleaned and planned again
# on estimated poses (ORB-SLAM3), as a user without true poses would, and reported beside it.
defaults:
  - demo_schema
  - _self_
  - override hydra/job_logging: stdout

out_dir: outputs/demo
data_dir: data/demo
survey_seed: 101          # an unseen greenhouse (the training set uses seeds 0..4)
survey_hall_width: 28.0   # m; the task works bed 15, so at least ~24 m
survey_end_x: 24.5        # m driven along the paved path
survey_fps: 10.0          # frames per second of the 0.5 m/s drive; at 5 ORB-SLAM3 lost the way back in half the runs (docs/experiments/2026-12-16-survey-loop.md)
train_overrides: [experiment=quick]
evaluate_overrides: [profile.repeats=5]
map_overrides: [fusion.max_depth=5.0]   # the paper's working range (crops and ground 0.8-5 m away)
cleanup_overrides: []
plan_overrides: []
task: conf/tasks/paper_system_test.yaml
estimated_poses: orbslam3  # the survey mapped again on estimated poses (orbslam3 | odometry | none); reported beside the true-pose map
skip_existing: false

hydra:
  run:
    dir: ${out_dir}
  output_subdir: null
  job:
    chdir: false
