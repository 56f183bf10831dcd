# python export.py [checkpoint=<run dir | actors.pt>] [format=onnx|pt2] [out=<file>]
# The deterministic actor alone, for an onboard computer; the observation layout goes in the file's metadata.
defaults:
  - export_schema
  - _self_
  - override hydra/job_logging: disabled

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
