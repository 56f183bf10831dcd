# The paper's reward (Eqs. 4-10, r_a) with two deviations that give a dense signal for the miss:
defaults:
  - paper
  - _self_
shaping_inside_window: true  # keep paying d_gain (d' - d) inside the 1 km window: sums to d_gain (d_0 - D_f)
d_gain: 1.0                  # 1 per km of path error removed (paper: 0.1), the same scale as the terminal term
terminal_gain: 5.0           # r_f = K - 5 D_f: 5 per km of terminal miss (paper: 1)
M: -20.0                     # a miss (> 5 km) scores below the worst hit, K - 5 * 5 = -15: r_f falls monotonically with D_f
w_override: 2.0              # with the geofence on: 2 per step it overrides an aircraft, so the actor learns to keep clear
