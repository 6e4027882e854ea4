# The paper's tracked robot (figure 7): an 80 cm chassis on 10 cm tracks. Its track gauge (centre
# to centre, 1.25 m) is set for the greenhouse, as a real machine's is: on the digital twin (1.0 m
# beds, 0.30 m furrows, 0.50 m furrows where a pole line stands) each track runs 0.125 m from its
# bed's edge, 0.075 m from the bed and 0.125 m from the next one in a plain furrow, and 0.05 m
# beside the poles (the twin's pole-line furrows are made for that).
length_m: 0.8        # chassis length along the tracks
width_m: 1.35        # outer width = gauge + one track; or auto with fit_on: twin | MAP (never the map planned on)
track_width_m: 0.10  # width of each track
fit_on: null         # with width_m: auto, the map the width is fitted on (docs/planning.md, "Greenhouse tasks")
