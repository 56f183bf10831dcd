# MADDPG (paper Sec. 4.3): Table 1's constants with the recipe's choices, each with its reason in
# glider_torchrl/rl/config.py:AlgoConfig (the schema, train_schema, holds them; this file adds nothing).
name: maddpg
