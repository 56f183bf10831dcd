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
# each critic on every aircraft's observation and action (Eqs. 18-20), read through two streams: the whole
# cluster, and its own (o, a) with its neighbours' actions (models.TwoStream): 0.40 km where the joint one alone gave 5.44 km
critic_scope: cluster_local
lr_actor: 0.001
lr_end_frac: 1.0
# the choices the paper leaves open (docs/results.md, "The paper's method as printed"), each with its reason:
updates_per_iter: 64  # 4 gradient steps per episode (16 clusters per iteration): each of the 12 critics learns the cluster
critic_depth: 3  # the whole-cluster critic: 3 x 128 reached 5.4 km where 2 x 128 reached 7.4 km
critic_layer_norm: true  # a whole-cluster critic (576 inputs) fits faster with its hidden layers normalised: 0.40 against 0.44 km
actor_layer_norm: true  # the actor's hidden activations stay of order one: without it one of seed 1's twelve actors never learned (6.37 km)
reward_scale: 0.1  # Eq. 6's bonus (2 per step) puts Q near 100, slow for Adam's steps: 0.40 km where 1 gave 0.57 km
actor_last_init: 0.003  # the actor starts at near-zero yaw acceleration, far from tanh's saturation: 0.40 against 0.45 km
grad_clip: 0.0
actor_preact_reg: 0.0
