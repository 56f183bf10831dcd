# Eqs. 4-10 and r_a; the paper gives the form, these constants are ours (glider_torchrl/config.py).
defaults:
  - reward_schema
K1: 1.0
K2: 0.1
K: 10.0
M: -10.0
r_a: -2.0
d_window_km: 1.0
d_gain: 0.1
d_bonus: 2.0
hit_km: 5.0
terminal_gain: 1.0
shaping_inside_window: false
