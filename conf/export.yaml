# export.py: checkpoint -> ONNX (verified with ONNX Runtime) + TorchScript (verified) + robot bundle.
defaults:
  - _self_
  - override hydra/callbacks: no_partial_output   # core/cli.py: a bad input leaves no output
checkpoint: null                  # a checkpoint folder; null = latest (best, else last) of run_dir
run_dir: outputs/train/segformer_b0   # training run used when checkpoint is null
output_dir: outputs/export        # export.json and model.torchscript.pt go here
bundle_dir: null                  # null = ${output_dir}/bundle
input_size: null                  # [H, W]; null = the checkpoint's input size
fold_decoder: true                # SegFormer: fold the decoder's projections, fusion and batch norm
                                  # (deploy/fold.py): same outputs (verified), about 3x fewer FLOPs;
                                  # its encoder convolutions read channels-last tokens
onnx:
  opset: 20                       # ONNX opset of model.onnx (20: GELU is one operator, which the
                                  # INT8 model keeps in float; 18 for runtimes without opset 20)
  exporter: auto                  # auto: TorchScript-based (its SegFormer graph runs ~25% cheaper here),
                                  # torch.export where that fails (Swin); or torchscript | dynamo
  tolerance: 1.0e-3               # max |ONNX Runtime - PyTorch| on logits and features, else the export fails
torchscript:
  enabled: true                   # false: no model.torchscript.pt
  tolerance: 1.0e-3               # max |TorchScript - PyTorch|, else the export fails
int8:                             # model.int8.onnx beside model.onnx: static INT8 (deploy/quantize.py)
  enabled: true                   # false: no model.int8.onnx
  calibration_images: 32          # training-split images, spread over the split, the activation ranges come from
  parity_split: test              # both models scored on it; the figures go to metadata.json's int8.parity
  format: qdq                     # qdq | qoperator (ONNX Runtime's QuantFormat)
  per_channel: false              # true: one weight scale per output channel (ran slower here, same mIoU)
  calibrate_method: minmax        # minmax | entropy | percentile
  nodes: no_attention             # no_attention: the attention's activation products stay float | all
  float_op_types: [LayerNormalization]  # operator types never quantized ([]: every one ONNX Runtime can)
  data:
    root: null                    # null = the data set the checkpoint was trained on
    layout: null                  # auto | folder | mmseg; null = the checkpoint's

hydra:
  run:
    dir: outputs/export/.hydra
  output_subdir: null
  job:
    chdir: false
