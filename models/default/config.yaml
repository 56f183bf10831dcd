env:
  agents: 12
  clusters: 32
  v_xy: 680.0
  v_z: 150.0
  z0: 15000.0
  dt: 2.0
  u_max: 0.02
  load_factor_max: 3.0
  space_x: 105000.0
  space_y: 75000.0
  space_z: 30000.0
  start_x:
  - 5000.0
  - 35000.0
  start_y:
  - 15000.0
  - 60000.0
  heading_deg:
  - -60.0
  - 60.0
  target_x:
  - 30000.0
  - 100000.0
  target_y:
  - 5000.0
  - 70000.0
  min_path_frac: 0.75
  reach_margin: 2000.0
  min_start_separation: 3000.0
  min_target_separation: 3000.0
  launch_clear_m: 1000.0
  launch_clear_s: 10.0
  collision_radius: 500.0
  neighbors: 3
  neighbor_scale: 20000.0
  wind_cue: true
  wind_estimate: mean
  arc_features: true
  assignment: preassigned
  target_values: []
  area_scale: 1.0
  record: false
  compile: false
wind:
  mode: gusty
  max: 30.0
  gust_fraction: 0.4
  modes: 6
  wavelength_km:
  - 5.0
  - 50.0
  period_s:
  - 20.0
  - 200.0
reward:
  K1: 1.0
  K2: 0.1
  K: 10.0
  M: -250.0
  r_a: -2.0
  d_window_km: 1.0
  d_gain: 1.0
  d_bonus: 2.0
  hit_km: 5.0
  terminal_gain: 50.0
  shaping_inside_window: true
  w_override: 2.0
algo:
  name: maddpg
  centralized_critic: true
  share_actor_params: true
  share_critic_params: true
  critic_scope: neighbors
  actor_gradient: own
  gamma: 0.99
  tau: 0.01
  lr_actor: 3.0e-05
  lr_critic: 0.0005
  lr_end_frac: 0.1
  buffer_size: 500000
  batch_size: 256
  updates_per_iter: 64
  actor_hidden: 128
  actor_depth: 2
  critic_hidden: 256
  critic_depth: 2
  activation: relu
  sigma_init: 0.1
  sigma_end: 0.02
  anneal_frac: 0.5
  grad_clip: 1.0
  warmup_episodes: 0
  actor_preact_reg: 1.0
  actor_layer_norm: false
  critic_layer_norm: true
  reward_scale: 0.1
  actor_last_init: 0.0
  residual_authority: 0.3
  residual_hidden: 128
  residual_depth: 2
  critic_map: true
  q_lower_bound: true
logger:
  backend: tensorboard
  project: glider-torchrl
teacher:
  name: planner
  baseline: planner
  rounds: 4
  clusters: 128
  epochs: 20
  lr: 0.001
  lr_decay: 0.6
  batch: 128
  bc_weight: 0.0
  q_filter: true
  critic_warmup_episodes: 320
  agents: []
  clone: null
  noise: 0.2
onboard:
  layers: true
  fence_m: 500.0
  fence_s: 60.0
  switch_m: 600.0
  switch_s: 100.0
  separation_m: 600.0
  separation_s: 10.0
  separation_dense_s: 15.0
  dense_per_1000km2: 4.5
  compile: true
  conflict_map: true
  map_baseline: planner
  planner_choice: true
  assign_every_s: 10.0
  assign_switch_km: 1.0
agents: 12
episodes: 1280
seed: 0
device: auto
resume: null
threads: 0
progress: false
eval:
  interval: 2
  rounds: 20
  seed: 10000
checkpoint:
  interval: 5
  save_buffer: false
  best_safety_km: 1.0
