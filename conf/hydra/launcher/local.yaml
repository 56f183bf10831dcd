# Parallel runs on this machine: python train.py -m hydra/launcher=local reward.K1=0.5,1.0
defaults:
  - joblib
n_jobs: 2
