# The digital twin's segmentation dataset (datasets.synthetic), rendered on first use.
root: data/synthetic/segmentation   # the data set folder (docs/design.md, "Formats: segmentation data sets")
layout: folder            # folder (the project's) | mmseg | auto (found from the files)
generate_synthetic: null  # root missing: null renders it only into data/synthetic/segmentation
                          # (a mistyped root is an error), true into any root, false never
synthetic: {}             # overrides of datasets.synthetic.SegmentationDatasetConfig
classes:                  # the class table of the label ids (docs/training.md, "Real images with colour masks (CWFID)")
  names: [background, planting_bed, furrow, paved_path]
  palette: [[0, 0, 0], [0, 127, 0], [127, 0, 0], [127, 127, 0]]
input_size: [480, 640]    # [H, W]; the paper's 640 x 480
crop_size: null          # [H, W]: train on random crops of the input_size image (whole image for validation)
train_split: train        # splits.csv split trained on
val_split: val            # split validated on (decides best/)
augment:                  # section 2.1.3
  enabled: true
  hflip_p: 0.5            # probability of a horizontal flip
  rotate: 90.0            # degrees, uniform in [-rotate, rotate]
  scale: [0.8, 1.2]       # random zoom range; pixels brought in by rotation or zoom are 255 (ignored)
  brightness: [0.8, 1.2]  # colour jitter factor ranges
  contrast: [0.9, 1.1]
  saturation: [0.9, 1.1]
expansion: 1              # 5 with offline=true: the paper's 5x offline expansion
offline: false            # true: expansion - 1 augmented copies per image, fixed once (same in every epoch)
num_workers: 2            # data loader processes
