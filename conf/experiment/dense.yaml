# @package _global_
# The recipe for dense clusters (models/dense): the planner for dense clusters (guidance.gains.BASELINES["dense"])
# teaches the actors by DAgger on clusters of 12, 24 and 48 aircraft, and their map is its map. Each value with
# its reason (the figures: docs/results.md, "One shared actor, any cluster size"):
#   python train.py experiment=dense
defaults:
  - two_stage
  - _self_
teacher:
  baseline: dense  # the strongest classical planner from 24 aircraft up, and level with the planner at 12
  agents: [12, 24, 48]  # trained where they fly: one size per round, each labelling as many aircraft decisions
  rounds: 5  # with the teacher's round, each of the three sizes twice
episodes: 0  # mixed sizes keep per-aircraft demonstrations; the MADDPG stage's critic reads whole clusters of 12
