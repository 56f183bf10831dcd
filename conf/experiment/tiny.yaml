# @package _global_
# End-to-end smoke configuration: trains and evaluates in seconds on a CPU.
#   python train.py experiment=tiny
defaults:
  - override /env: tiny
agents: 3
episodes: 16
env:
  clusters: 4  # the recipe's MADDPG stage flies 64
onboard:
  compile: false  # a tiny batch: the compile would cost more than it saves
algo:
  buffer_size: 5000
  batch_size: 32
  updates_per_iter: 4
  actor_hidden: 16
  critic_hidden: 32
eval:
  interval: 2
  rounds: 4
checkpoint:
  interval: 1
teacher:
  rounds: 1
  clusters: 4
  epochs: 2
  batch: 8
  critic_warmup_episodes: 4  # one iteration of critic burn-in, then three with actor updates
