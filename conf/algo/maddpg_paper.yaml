# The paper's own constants (Table 1) with nothing added: one network per aircraft, each critic on the
# whole cluster (Eqs. 18-20 as printed), no clipping, no penalty, constant rates. Its three seeds on the paper's
# test: docs/results.md, "The paper's method as printed".
defaults:
  - /budget/paper@_global_  # Table 1: 3000 episodes
  - _self_
  - override /teacher@_global_.teacher: none  # the paper trains from scratch: no planner to clone
name: maddpg_paper
actor_gradient: own  # Eq. 18: actor i by its own critic, the others' actions as replayed
share_actor_params: false
share_critic_params: false
# every aircraft's (o, a), as Eqs. 18-20 print, through two streams (models.TwoStream): the local inputs get their own
critic_scope: cluster_local
lr_actor: 0.001
lr_end_frac: 1.0
# the choices the paper leaves open, each with its reason (figures: docs/results.md, "The paper's method as printed"):
updates_per_iter: 64  # 4 gradient steps per episode (16 clusters per iteration): each of the 12 critics learns the cluster
critic_depth: 3  # the whole-cluster critic learns more with a third hidden layer
critic_layer_norm: true  # a whole-cluster critic (576 inputs) fits faster with its hidden layers normalised
actor_layer_norm: true  # the actor's hidden activations stay of order one, so every one of the twelve actors learns
reward_scale: 0.1  # Eq. 6's bonus (2 per step) puts Q near 100, slow for Adam's steps of order lr
actor_last_init: 0.003  # the actor starts at near-zero yaw acceleration, far from tanh's saturation
grad_clip: 0.0
actor_preact_reg: 0.0
