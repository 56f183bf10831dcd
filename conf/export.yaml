# python export.py [checkpoint=<run dir | actors.pt>] [what=actor|onboard] [format=onnx|pt2] [out=<file>]
# The deterministic actor alone, or the whole onboard step, for an onboard computer; the layout goes in the metadata.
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
