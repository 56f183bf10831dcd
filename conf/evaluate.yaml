# python evaluate.py [checkpoint=<run dir | actors.pt>] [policy=learned|baseline|both] [wind.max=40] ...
# Defaults are the paper's test (Sec. 5): 100 rounds, 12 aircraft, wind up to 30 m/s.
# With a checkpoint, the scenario defaults to the one it was trained on (agents, dt, ...);
# env.* overrides on the command line still apply, and wind/reward come from this file.
defaults:
  - evaluate_schema
  - env: paper
  - wind: gusty
  - reward: paper
  - _self_
  - override hydra/job_logging: disabled

agents: 12
rounds: 100
seed: 2024
policy: learned
checkpoint: null        # null: models/reference/actors.pt
report: null
figures: true
trajectories: true
device: cpu

hydra:
  run:
    dir: outputs/eval/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
