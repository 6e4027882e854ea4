# Your own labelled images in the project layout: images/, labels/, splits.csv
# (name,split,greenhouse,growth_stage). python train.py dataset=folder dataset.root=/path/to/data
defaults:
  - synthetic
  - _self_
root: ???
layout: folder
generate_synthetic: false
