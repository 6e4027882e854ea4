# @package input
# The default synthetic survey drive (mapping/survey.py), rendered by the digital twin on first use.
sequence: ""
trajectory: null
max_dt: 0.02
first: 0
last: -1
step: 1
