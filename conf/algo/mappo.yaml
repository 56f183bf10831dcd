# MAPPO on the correction of the planner (rl/mappo.py): TorchRL's ClipPPOLoss and GAE, a centralised critic, on
# the default recipe's correction and inputs, measured beside MADDPG on the same bars (docs/results.md).
#   python train.py algo=mappo
name: mappo
lr_actor: 3.0e-4  # the clipped ratio bounds each update's step, so the policy takes PPO's usual rate
actor_preact_reg: 0.1  # a weaker pull to the planner than MADDPG's: a policy gradient is small beside it
batch_size: 320  # cluster decisions per minibatch: 5 per epoch of the 1600 an iteration flies
updates_per_iter: 50  # 10 epochs of 5 minibatches
