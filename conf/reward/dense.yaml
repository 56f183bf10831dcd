# The recipe's reward: Eqs. 4-10 and r_a with a dense signal for the miss and the override cost; every value
# is the schema's default, with its reason (glider_torchrl/env/reward.py:RewardConfig).
defaults:
  - reward_schema
