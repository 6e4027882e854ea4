# A robot scaled to the authors' small real map (shared/data/paper_grid_maps/grid_map_small.csv,
# 3 cm cells, beds of 0.24-0.27 m, furrows of about 0.12 m): a 30 cm chassis on 3 cm tracks whose
# gauge (0.42 m, centre to centre) spans a bed and one furrow.
length_m: 0.3
width_m: 0.45
track_width_m: 0.03
fit_on: null
