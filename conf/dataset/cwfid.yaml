# CWFID (../shared/data/cwfid): 60 real field images, soil / crop / weed, converted first with
#   python -m datasets.colour_masks ../shared/data/cwfid/images ../shared/data/cwfid/annotations \
#     data/cwfid --classes conf/dataset/cwfid.yaml --image-suffix _image --mask-suffix _annotation \
#     --splits ../shared/data/cwfid/train_test_split.yaml
# then python train.py dataset=cwfid (docs/training.md, "Real images with colour masks (CWFID)").
# Any other class table works the same way: dataset=folder dataset.root=... dataset.classes.names=[...]
# dataset.classes.palette=[...]; the converter reads the table from this file's classes: key.
defaults:
  - folder
  - _self_
root: data/cwfid
classes:
  names: [soil, crop, weed]
  palette: [[0, 0, 0], [0, 255, 0], [255, 0, 0]]   # RGB, as in the published annotation PNGs
