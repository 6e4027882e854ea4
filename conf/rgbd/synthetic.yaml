# @package _global_
# The default synthetic survey drive (datasets/synthetic/survey.py), rendered by the digital twin on first use.
input:
  sequence: ""
  trajectory: null
  max_dt: 0.02
  first: 0
  last: -1
  step: 1
poses:
  # The twin's depth noise and vignetting are fixed in the image: the geometric term pulls a
  # drive along a plain path and a wall to zero motion (survey ATE 5.75 m); photometric only: 0.30 m
  odometry_term: color
