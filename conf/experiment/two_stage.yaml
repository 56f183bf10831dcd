# @package _global_
# The two-stage recipe (the default until 8b2a5a5): 1. the classical planner teaches the actors by DAgger
# (rl/teacher.py); 2. MADDPG trains a bounded residual on the frozen clone (rl/models.py:ResidualActor). Each value
# with its reason (the figures: docs/results.md, "Reinforcement learning past the teacher"):
#   python train.py experiment=two_stage
defaults:
  - override /teacher: dagger
onboard:
  planner_choice: false  # the clone reads the map, not the planner's own action: it is taught that
env:
  clusters: 64  # MADDPG stage: 64 episodes per iteration, so each update draws from many scenarios
algo:
  actor_hidden: 256  # the clone needs the width: a 2 x 64 actor imitates the planner far less precisely
  actor_depth: 3
  residual_authority: 0.15  # the residual moves an action by at most 15% of its range: it cannot undo the clone
  actor_gradient: team
  actor_preact_reg: 0.02
episodes: 640  # the MADDPG stage, after the DAgger rounds: 5 iterations of burn-in, 5 of actor updates
