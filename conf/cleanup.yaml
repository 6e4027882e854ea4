# python -m planning.cleanup [key=value ...]   (docs/planning.md, "Map cleanup")
# The explicit, optional step between mapping and planning: repairs of a built map, written as
# a cleaned map plus a layer of every edit (the planner never edits a map itself).
defaults:
  - cleanup_schema
  - _self_
  - override hydra/job_logging: stdout
  - override hydra/callbacks: no_partial_output   # core/cli.py: a bad input leaves no output

map: outputs/infer_rgbd/survey_56m_given/grid_map.yaml   # infer_rgbd.py's default output
output_dir: null              # null = a folder "cleaned" beside the map
fill_unknown_seams_m: 0.5     # fill enclosed unknown seams up to this thick along the beds (null = off)
remove_path_specks_m2: 0.005   # background specks up to this area touching the paved path take their neighbours' class (null = off)
fit_furrow_rows_margin_m: null  # each furrow made the straight band of one width fitted to its cells; a cell is furrow when its centre lies this far inside the band (null = off; docs/experiments/2026-12-24-row-fit-margin.md)
close_furrow_breaks_m: 0.2    # planting_bed runs up to this long that break a furrow become furrow (null = off)
pad_beds_m: 0.05              # paved-path cells up to this far in front of a bed's end become bed: a keep-out for the tracks (null = off; docs/experiments/2026-12-24-bed-padding.md)
pad_poles_m: null             # furrow and bed cells up to this far from a pole (a background blob <= 0.4 m across, off the path) become background: a keep-out for tracks and body (null = off; docs/experiments/2026-12-25-judging-built-maps.md)
fallback_fit_furrow_rows_margin_m: 0.0125  # also write fallback/: the map cleaned with the row fit at this margin and no bed padding, on which python -m planning works only the beds it cannot work on the cleaned map (null = none; docs/planning.md, "Fallback map")
fallback_close_furrow_breaks_m: 0.2  # the fallback map's break closing, its own so that it opens furrow mouths also when close_furrow_breaks_m is off (null = none; docs/experiments/2026-12-25-fallback-breaks.md)

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
