# python -m benchmarks.paper_tables [key=value ...]   (writes docs/results.md; docs/training.md, "Paper tables")
# Trains every row of the paper's Tables 1/2 (losses) and 4 (networks) with each seed through
# train.py, evaluates each run on the test split, and writes mean +/- std per row and whether
# each claim of the paper holds. A killed run resumes: finished jobs are kept, a job with a
# checkpoint continues from it. experiment=paper is the GPU recipe.
defaults:
  - _self_
  - override hydra/job_logging: stdout
  - override hydra/callbacks: no_partial_output   # core/cli.py: a bad input leaves no output

experiment: table_cpu       # train.py's experiment for every job: table_cpu (2 CPU cores) | paper (GPU) | cpu | quick
seeds: [0, 1, 2]
train_overrides: []         # more train.py overrides for every job, e.g. ['dataset.root=my_data', dataset=folder]
out_dir: outputs/paper_tables
results: docs/results.md
device: auto                # evaluation device (training follows train.py's device=auto)
profile_input_size: [480, 640]   # params, GFLOPs and FPS at the paper's 640 x 480 (first seed only)
tables: [1, 4]              # the tables made: [1] = the loss rows only (Tables 1 and 2), [4] = the networks

# One training configuration per row; a row appears in each table it lists. The baselines use
# plain cross-entropy like the "original" SegFormer; every row uses the experiment's optimizer
# (the paper's per-model Table 3 values are not in its text).
rows:
  - {name: CE, tables: [1, 4], label: "SegFormer-B0, CE (ori)", overrides: [loss=ce]}
  - {name: Dice, tables: [1], label: "SegFormer-B0, Dice", overrides: [loss=dice]}
  - {name: WCE+Dice, tables: [1, 4], label: "SegFormer-B0, WCE + Dice (adj; alpha 0.7, eq. 4)", overrides: [loss=wce_dice]}
  - {name: sqrtWCE+Dice, tables: [1], label: "SegFormer-B0, WCE + Dice, tempered weights", overrides: [loss=sqrt_wce_dice]}
  - {name: PSPNet, tables: [4], label: "PSPNet-R50, CE", overrides: [model=pspnet, loss=ce]}
  - {name: DeepLabV3+, tables: [4], label: "DeepLabV3+-R50, CE", overrides: [model=deeplabv3plus, loss=ce]}
  - {name: Swin-T, tables: [4], label: "Swin-T + UperNet, CE", overrides: [model=swin_upernet, loss=ce]}

# The paper's claims, each a comparison of one row with others on one measure: higher / lower
# (by more than the seed spread) or same (within it). paper: the paper's difference, if it gives one.
claims:
  - {text: "the joint loss raises furrow IoU over CE alone (paper: +3.9 points)", row: WCE+Dice, versus: [CE], measure: furrow_iou, expect: higher, paper: 0.039}
  - {text: "the joint loss raises OA over Dice alone (paper: +2.3 points)", row: WCE+Dice, versus: [Dice], measure: overall_accuracy, expect: higher, paper: 0.023}
  - {text: "SegFormer-B0 matches the three baselines in mIoU", row: WCE+Dice, versus: [PSPNet, DeepLabV3+, Swin-T], measure: miou, expect: same}
  - {text: "SegFormer-B0 has far fewer parameters than the baselines", row: WCE+Dice, versus: [PSPNet, DeepLabV3+, Swin-T], measure: params, expect: lower}
  - {text: "SegFormer-B0 runs at a higher frame rate than the baselines", row: WCE+Dice, versus: [PSPNet, DeepLabV3+, Swin-T], measure: fps, expect: higher}

# Real images: rows trained and evaluated the same way on real data sets with their own class
# tables (root: the converted folder; a row whose folder is absent is listed as not made).
# CWFID: converted by the command in docs/training.md, "Real images with colour masks (CWFID)".
real_rows:
  - {name: CWFID, label: "SegFormer-B0 on CWFID (real field images: soil / crop / weed)", root: data/cwfid, overrides: [dataset=cwfid, "dataset.input_size=[192,256]"]}

# What the short schedule costs (issue: say it against a longer one on one row): this row
# trained again `iterations` long (1280: the cpu experiment's schedule until 2026-12-23) with `seeds`
# (among `seeds` above).
schedule_check:
  row: WCE+Dice
  iterations: 1280
  seeds: [0]

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
