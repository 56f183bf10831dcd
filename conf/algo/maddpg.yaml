# MADDPG (paper Sec. 4.3, Table 1), centralised critics and decentralised actors.
defaults:
  - algo_schema
name: maddpg
centralized_critic: true
share_actor_params: false
share_critic_params: false
gamma: 0.99
tau: 0.01
lr_actor: 0.001
lr_critic: 0.0005
buffer_size: 500000
batch_size: 256
updates_per_iter: 16
actor_hidden: 64
actor_depth: 2
critic_hidden: 128
critic_depth: 2
activation: relu
sigma_init: 0.4
sigma_end: 0.05
anneal_frac: 0.5
grad_clip: 1.0
warmup_episodes: 0
