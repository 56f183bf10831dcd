# @package _global_
# MADDPG from scratch (models/reference), the recipe before the teacher: the actors (2 x 64) on their observation
# alone. Each value with its reason (the figures: docs/results.md, "MADDPG from scratch"):
#   python train.py experiment=scratch
defaults:
  - override /teacher: none
onboard:
  conflict_map: false  # the actors read their observation alone
  planner_choice: false
env:
  clusters: 16  # 16 episodes per iteration
algo:
  actor_hidden: 64  # 2 x 64
  residual_authority: 0.0  # no planner to correct: the actors' own weights train
  actor_gradient: team  # DDPGLoss's default: every critic's value with every action the actors' current one
  actor_preact_reg: 0.02  # keeps the shared tanh actor out of saturation, where its gradient vanishes
  lr_actor: 3.0e-4  # at Table 1's 1e-3 the shared tanh actor can saturate early and stall
  critic_hidden: 128
  critic_map: false
  critic_layer_norm: false
  q_lower_bound: false
  reward_scale: 1.0
  sigma_init: 0.3  # exploration std on the scale of the whole action range
  sigma_end: 0.05
  updates_per_iter: 32
reward:
  terminal_gain: 5.0  # 5 per km sharpens precision below 1 km
  M: -20.0  # below the worst hit, 10 - 5 x 5 = -15
eval:
  interval: 10
episodes: 12000  # more episodes still lift the hit rate (Table 1 says 3000)
