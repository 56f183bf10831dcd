# Ablation: each critic sees only its own aircraft (independent DDPG).
defaults:
  - maddpg
  - _self_
name: iddpg
centralized_critic: false
