# A multi-bed task on the authors' real map (shared/data/paper_grid_maps/grid_map_small.csv):
# work beds 3, 7 and 11, counted from the x = 0 end of the paved path.
start: entrance
goals:
  - {bed: 3, operate: true}
  - {bed: 7, operate: true}
  - {bed: 11, operate: true}
end: exit
