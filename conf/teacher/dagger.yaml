# @package _global_
# The default recipe, in two stages (glider_torchrl/rl/trainer.py): 1. the classical planner teaches the actors
# by DAgger (rl/teacher.py; its values are the schema's, rl/config.py:TeacherConfig); 2. MADDPG trains a bounded
# residual on the frozen clone against the configured reward (rl/maddpg.py). This file is the one place where
# the recipe sets other groups; each value with its reason (docs/results.md, "Reinforcement learning past the
# teacher", has the figures):
defaults:
  - /teacher/teacher_schema@teacher
env:
  conflict_map: true  # the actors read the planner's conflict map: its avoidance is learnable from it
  clusters: 64  # MADDPG stage: 64 episodes per iteration, so each update draws from many scenarios
algo:
  actor_hidden: 256  # the clone needs the width: 3 x 256, 0.27-0.30 km alone after 4 rounds; 2 x 64, 0.51-0.57
  actor_depth: 3
  residual_authority: 0.15  # the residual moves an action by at most 15% of its range: it cannot undo the clone
  critic_map: true  # the critic reads the conflict map the actor reads, so it can rate the avoidance
  critic_layer_norm: true  # RLPD's LayerNorm critic: bounded extrapolation on the clone's narrow data
  critic_hidden: 256
  q_lower_bound: true  # Cal-QL: without it the young critic underrates the clone and the actors drift (0.19 km)
  reward_scale: 0.1  # Q of order 5: the critic calibrates in 2 iterations, not 10
  sigma_init: 0.1  # exploration on the scale of the residual's authority
  sigma_end: 0.02
  lr_actor: 3.0e-5  # 1e-4 took the miss from 0.12 to 0.32 km in 6 iterations; 3e-5 holds it and sharpens the body
  updates_per_iter: 64
reward:
  terminal_gain: 50.0  # 50 per km of miss: precision outweighs the control term r_u within the residual's range
  M: -250.0  # below the worst hit, 10 - 50 x 5 = -240: Eq. 10 falls with the miss (M = -20 paid a 5 km miss more)
eval:
  interval: 2  # MADDPG iterations between evaluations: 9 points on the stage's curve
episodes: 1280  # 20 iterations after the 640 DAgger episodes: three seeds sharing 2 cores stay within 30 minutes
