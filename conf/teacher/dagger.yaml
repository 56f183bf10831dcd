# @package _global_
# The default recipe, in two stages (glider_torchrl/rl/trainer.py): 1. the classical planner teaches the actors
# by DAgger (rl/teacher.py; its values are the schema's, rl/config.py:TeacherConfig); 2. MADDPG trains a bounded
# residual on the frozen clone against the configured reward (rl/maddpg.py). This file is the one place where
# the recipe sets other groups; each value with its reason (the figures: docs/results.md, "Reinforcement learning
# past the teacher" and "Actors taught by the planner"):
defaults:
  - /teacher/teacher_schema@teacher
onboard:
  conflict_map: true  # the actors read the planner's conflict map: its avoidance is learnable from it
  map_baseline: ${teacher.baseline}  # the map in the teacher's terms: it shows the choice the actors are taught
env:
  clusters: 64  # MADDPG stage: 64 episodes per iteration, so each update draws from many scenarios
algo:
  actor_hidden: 256  # the clone needs the width: a 2 x 64 actor imitates the planner far less precisely
  actor_depth: 3
  residual_authority: 0.15  # the residual moves an action by at most 15% of its range: it cannot undo the clone
  critic_map: true  # the critic reads the conflict map the actor reads, so it can rate the avoidance
  critic_layer_norm: true  # RLPD's LayerNorm critic: bounded extrapolation on the clone's narrow data
  critic_hidden: 256
  q_lower_bound: true  # Cal-QL: without it the young critic underrates the clone and the actors drift
  reward_scale: 0.1  # Q of order 5: the critic calibrates within the burn-in
  sigma_init: 0.1  # exploration on the scale of the residual's authority
  sigma_end: 0.02
  lr_actor: 3.0e-5  # a slow actor holds the clone and sharpens the body; faster, the actors drift from it
  updates_per_iter: 64
reward:
  terminal_gain: 50.0  # 50 per km of miss: precision outweighs the control term r_u within the residual's range
  M: -250.0  # below the worst hit, 10 - 50 x 5 = -240, so Eq. 10 falls with the miss
eval:
  interval: 2  # MADDPG iterations between evaluations: a point on the stage's curve every other iteration
episodes: 640  # the MADDPG stage, after the 640 DAgger episodes: 5 iterations of burn-in, 5 of actor updates; longer, the tail grows
