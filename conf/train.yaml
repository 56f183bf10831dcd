# python train.py [agents=12] [wind.max=30] [reward.K1=...] [algo=iddpg] [logger=csv] ...
# Every default is in the schema (glider_torchrl/config.py); `python train.py --cfg job` prints them.
defaults:
  - train_schema
  - env: paper
  - wind: gusty
  - reward: dense   # reward=paper: Eq. 6 and Eq. 10 as printed
  - teacher: planner  # a correction of the planner; dagger: imitate it first; none: MADDPG from scratch
  - algo: maddpg
  - logger: tensorboard
  - _self_
  - experiment: null  # a preset that overrides the above, e.g. experiment=tiny
  - override hydra/job_logging: disabled  # keep stdout for the progress bar; TensorBoard holds the metrics

hydra:
  run:
    dir: outputs/train/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: outputs/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}_${hydra.job.override_dirname}
  job:
    chdir: false
    config:
      override_dirname:
        exclude_keys: [seed, device, progress, threads, teacher.clone]  # a path in a directory name nests it
  callbacks:
    sweep_summary:
      _target_: glider_torchrl.sweep.SweepSummary
