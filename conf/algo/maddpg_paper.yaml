# The paper's own constants (Table 1) with nothing added: one network per aircraft, each critic on the
# whole cluster (Eqs. 18-20 as printed), no clipping, no penalty, constant rates.
defaults:
  - algo_schema
  - _self_
name: maddpg_paper
share_actor_params: false
share_critic_params: false
critic_scope: cluster
lr_actor: 0.001
lr_end_frac: 1.0
updates_per_iter: 16
grad_clip: 0.0
actor_preact_reg: 0.0
