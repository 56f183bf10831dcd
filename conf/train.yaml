# python train.py [agents=12] [wind.max=30] [reward.K1=...] [algo=iddpg] [logger=csv] ...
defaults:
  - train_schema
  - env: paper
  - wind: gusty
  - reward: dense   # reward=paper: Eq. 6 exactly as printed
  - algo: maddpg
  - logger: tensorboard
  - _self_
  - experiment: null  # a preset that overrides the above, e.g. experiment=tiny
  - override hydra/job_logging: disabled  # keep stdout for the progress bar; TensorBoard holds the metrics

agents: 12          # aircraft per cluster (paper Sec. 5)
episodes: 12000     # Table 1 says 3000; twice the earlier 6000 lifts the hit rate of seed 0 from 99.42 to 99.75%, every seed >= 99.5% (docs/results.md)
seed: 0
device: auto        # cuda when present, else cpu
resume: null        # a run directory to continue
threads: 0          # torch threads, 0 = default
progress: true
eval:
  interval: 10      # iterations between evaluations on fixed scenarios (logged under eval/)
  rounds: 20
  seed: 10000
checkpoint:
  interval: 5       # iterations between atomic checkpoints
  save_buffer: false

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
        exclude_keys: [seed, device, progress]
  callbacks:
    sweep_summary:
      _target_: glider_torchrl.sweep.SweepSummary
