# Ablation: each critic sees only its own aircraft (independent DDPG).
defaults:
  - _self_
name: iddpg
centralized_critic: false
