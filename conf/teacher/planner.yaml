# @package _global_
# The default recipe (glider_torchrl/rl/trainer.py): the classical planner flies onboard, and MADDPG trains a
# bounded correction of its action against the configured reward (rl/models.py:PlannerResidual). No imitation:
# the correction's output layer starts at zero, so training starts at the planner's figures. This file is the one
# place where the recipe sets other groups; each value with its reason (the figures: docs/results.md):
defaults:
  - /teacher/teacher_schema@teacher
teacher:
  name: planner
onboard:
  conflict_map: true  # the correction reads the planner's conflict map ...
  planner_choice: true  # ... and the planner's own action in it: its base
  map_baseline: ${teacher.baseline}
env:
  clusters: 32  # episodes per iteration: many scenarios per update, and a point on the curve every minute
algo:
  actor_hidden: 128  # the correction, 2 x 128
  residual_authority: 0.3  # the correction moves an action by at most 30% of its range: room for the reward to trade
  critic_map: true  # the critic reads what the actor reads, the planner's action included
  critic_layer_norm: true  # a LayerNorm critic against a cold critic's extrapolation (RLPD, DAWN)
  critic_hidden: 256
  reward_scale: 0.1  # Q of order 5
  q_lower_bound: true  # Cal-QL: the critic's target at least the flown return, so it is warm when the actor moves
  actor_gradient: own  # Eq. 18: each correction by its own critic, the neighbours' actions as flown
  actor_preact_reg: 1.0  # the correction's pre-tanh output pulled to zero: it moves off the planner only for a clear gain
  sigma_init: 0.1  # exploration on the scale of the correction's authority
  sigma_end: 0.02
  lr_actor: 3.0e-5  # a slow actor: faster, the critic's noisy action gradient moves the body away from the planner
  updates_per_iter: 64
reward:
  terminal_gain: 50.0  # 50 per km of miss: precision outweighs the control term r_u within the correction's range
  M: -250.0  # below the worst hit, 10 - 50 x 5 = -240, so Eq. 10 falls with the miss
eval:
  interval: 2  # a point on the curve every other iteration
episodes: 1280  # 40 iterations: the run within 10 minutes on 2 CPU cores
