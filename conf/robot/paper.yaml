# The paper's tracked robot (figure 7): an 80 cm chassis on 10 cm tracks. Its track gauge (centre
# to centre, 1.30 m) is set to the greenhouse's bed pitch (a 1.0 m bed plus a 0.30 m furrow on the
# digital twin), as a real machine's is, so each track runs in the middle of a furrow.
length_m: 0.8
width_m: 1.4         # outer width = gauge + one track; or auto with fit_on: twin | MAP (never the map planned on)
track_width_m: 0.10
fit_on: null
