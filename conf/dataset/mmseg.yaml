# A dataset in the mmseg layout: img_dir/{train,val,test}/, ann_dir/{train,val,test}/ (NAME.png).
# python train.py dataset=mmseg dataset.root=/path/to/data
defaults:
  - synthetic
  - _self_
root: ???
layout: mmseg
generate_synthetic: false
