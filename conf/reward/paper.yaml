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
# Safety shaping (ours, off here; glider_torchrl/reward.py:safety_shaping): graded penalties before
# the fact, where r_a fires only inside the radius or outside the space
w_conflict: 0.0     # per step at a predicted straight-line closest approach of 0 m ...
conflict_m: 1000.0  # ... falling linearly to 0 at this distance (m) ...
conflict_s: 10.0    # ... within this horizon (s)
w_edge: 0.0         # per step at the edge of the task space, falling linearly to 0 ...
edge_m: 2000.0      # ... this far (m) inside it
w_override: 0.0     # with env.shield=true: per step the shield overrides an aircraft's action
