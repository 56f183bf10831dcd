# @package _global_
# The paper's method as printed: MADDPG from scratch with Table 1's constants (algo=maddpg_paper), Eq. 6 and
# Eq. 10 as printed (reward=paper), no onboard layers. Its three seeds on the paper's test: docs/results.md,
# "The paper's method as printed".
#   python train.py experiment=paper seed=S
defaults:
  - override /algo: maddpg_paper
  - override /reward: paper
  - override /teacher: none  # the paper trains from scratch: no planner to correct or clone
onboard:
  layers: false  # the actors fly alone: no geofence, switch or separation layer
  conflict_map: false  # the actors read their observation alone
  planner_choice: false
env:
  clusters: 16  # 16 episodes per iteration
eval:
  interval: 10
episodes: 3000  # Table 1: number of training episodes
