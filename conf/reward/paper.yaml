# Eq. 6 and Eq. 10 as printed (the constants the paper leaves open stay the schema's).
defaults:
  - reward_schema
  - _self_
M: -10.0
d_gain: 0.1
terminal_gain: 1.0
shaping_inside_window: false
w_override: 0.0
