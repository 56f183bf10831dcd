# Ablation: each critic sees only its own aircraft (independent DDPG).
defaults:
  - algo_schema
  - _self_
name: iddpg
centralized_critic: false
