# python evaluate.py [checkpoint=<run dir | actors.pt>] [policy=learned|baseline|both] [wind.max=40] ...
# The paper's test (Sec. 5): 100 rounds, 12 aircraft, wind up to 30 m/s. With a checkpoint, the scenario is
# the one it was trained and flown with; env.* overrides on the command line still apply.
defaults:
  - evaluate_schema
  - env: paper
  - wind: gusty
  - reward: paper
  - _self_
  - override hydra/job_logging: disabled

hydra:
  run:
    dir: outputs/eval/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
