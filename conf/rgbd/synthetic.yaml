# @package _global_
# The default synthetic survey drive (datasets/synthetic/survey.py), rendered by the digital twin on first use.
input:
  sequence: ""              # sequence folder or bag; "" = the default survey (rendered on first use)
  trajectory: null          # a TUM trajectory file used as given poses; null = the sequence's own
  max_dt: 0.02              # s; colour, depth and poses paired within this
  first: 0                  # frames used: first .. last (-1 = to the end), every step-th
  last: -1
  step: 1
poses:
  # The twin's depth noise and vignetting are fixed in the image: the geometric term pulls a
  # drive along a plain path and a wall to zero motion (survey ATE 5.75 m); photometric only: 0.30 m
  odometry_term: color
