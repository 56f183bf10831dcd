# The paper's own constants (Table 1) with nothing added: no gradient clipping, no warm-up.
defaults:
  - maddpg
  - _self_
name: maddpg_paper
grad_clip: 0.0
warmup_episodes: 0
