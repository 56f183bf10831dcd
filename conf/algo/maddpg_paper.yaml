# The paper's own constants (Table 1) with nothing added: one network per aircraft, each critic on the
# whole cluster (Eqs. 18-20 as printed), no clipping, no penalty, constant rates. Its three seeds on the paper's
# test: docs/results.md, "The paper's method as printed".
# The recipe around it (its budget, reward and no teacher) is the preset experiment=paper.
name: maddpg_paper
share_actor_params: false
share_critic_params: false
# every aircraft's (o, a), as Eqs. 18-20 print, through two streams (models.TwoStream): the local inputs get their own
critic_scope: cluster_local
lr_actor: 0.001
lr_end_frac: 1.0
# the choices the paper leaves open, each with its reason (figures: docs/results.md, "The paper's method as printed"):
critic_depth: 3  # the whole-cluster critic learns more with a third hidden layer
actor_layer_norm: true  # the actor's hidden activations stay of order one, so every one of the twelve actors learns
actor_last_init: 0.003  # the actor starts at near-zero yaw acceleration, far from tanh's saturation
grad_clip: 0.0
actor_preact_reg: 0.0
actor_hidden: 64  # Table 1's actor, 2 x 64
critic_hidden: 128
residual_authority: 0.0  # no planner to correct: each actor's own weights train
critic_map: false  # each critic reads the whole cluster's (o, a), as printed
q_lower_bound: false  # the TD(0) target as printed
sigma_init: 0.3  # Eq. 13's exploration on the scale of the whole action range
sigma_end: 0.05
