# The paper's own constants (Table 1) with nothing added: no gradient clipping, no warm-up.
defaults:
  - maddpg
  - _self_
name: maddpg_paper
share_actor_params: false
share_critic_params: false
critic_scope: cluster      # Eqs. 18-20 as printed: each critic sees the whole cluster
updates_per_iter: 16
grad_clip: 0.0
warmup_episodes: 0
lr_actor: 0.001            # Table 1
lr_end_frac: 1.0           # Table 1: constant rates
actor_preact_reg: 0.0
