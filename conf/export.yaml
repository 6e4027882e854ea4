# export.py: checkpoint -> ONNX (verified with ONNX Runtime) + TorchScript (verified) + robot bundle.
defaults:
  - _self_
  - override hydra/callbacks: no_partial_output   # core/cli.py: a bad input leaves no output
checkpoint: null                  # a checkpoint folder; null = latest (best, else last) of run_dir
run_dir: outputs/train/segformer_b0
output_dir: outputs/export        # export.json and model.torchscript.pt go here
bundle_dir: null                  # null = ${output_dir}/bundle
input_size: null                  # [H, W]; null = the checkpoint's input size
fold_decoder: true                # SegFormer: fold the decoder's projections, fusion and batch norm
                                  # (deploy/fold.py): same outputs (verified), about 3x fewer FLOPs
onnx:
  opset: 18
  exporter: auto                  # auto: TorchScript-based (its SegFormer graph runs ~25% cheaper here),
                                  # torch.export where that fails (Swin); or torchscript | dynamo
  tolerance: 1.0e-3               # max |ONNX Runtime - PyTorch| on logits and features, else the export fails
torchscript:
  enabled: true
  tolerance: 1.0e-3               # max |TorchScript - PyTorch|, else the export fails

hydra:
  run:
    dir: outputs/export/.hydra
  output_subdir: null
  job:
    chdir: false
