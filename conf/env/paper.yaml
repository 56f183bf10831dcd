# The paper's scenario (Sec. 5) and the onboard layers: every value is the schema's default, with its reason
# (glider_torchrl/sim/config.py:ScenarioConfig, glider_torchrl/onboard/stack.py:OnboardConfig).
defaults:
  - env_schema
