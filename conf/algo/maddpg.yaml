# MADDPG (paper Sec. 4.3): Table 1's constants, centralised critics and decentralised actors,
# with parameter sharing across the identical aircraft (algo=maddpg_paper: one network per aircraft).
defaults:
  - algo_schema
name: maddpg
centralized_critic: true
share_actor_params: true    # identical aircraft: one actor network, still run per aircraft on its own observation
share_critic_params: true   # one centralised critic shared by the aircraft: 12x the data per weight
critic_scope: neighbors     # Q_i(o_i, a_i, a_neighbours): learns in 1/3 of the episodes of the whole-cluster input (docs/results.md)
gamma: 0.99
tau: 0.01
lr_actor: 0.0003            # Table 1: 1e-3; at 1e-3 the shared tanh actor can saturate early and stall (docs/results.md)
lr_critic: 0.0005
lr_end_frac: 0.1            # both rates fall linearly to 1/10 over the run. Measured on 3 seeds with the geofence alone: 0.419 /
# 0.335 / 0.289 km against 0.333 / 0.339 / 0.315 km at constant rates, within the seed spread; the default's seeds ran with it
buffer_size: 500000
batch_size: 256
updates_per_iter: 32        # gradient steps after each iteration (16 episodes, 800 transitions)
actor_hidden: 64
actor_depth: 2
critic_hidden: 128
critic_depth: 2
activation: relu
sigma_init: 0.3
sigma_end: 0.05
anneal_frac: 0.5
grad_clip: 1.0
warmup_episodes: 0
actor_preact_reg: 0.02      # keeps the pre-tanh action of order one: without it the actor can saturate and stall
actor_update_every: 1
actor_warmup_updates: 0
actor_residual: false       # true: start from the arcs' flight director and learn a correction (docs/results.md)
actor_authority: 0.0
