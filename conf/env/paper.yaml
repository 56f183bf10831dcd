# The paper's scenario (Sec. 5); every open choice is explained in glider_torchrl/config.py:EnvConfig.
defaults:
  - env_schema
agents: ${agents}
clusters: 16            # clusters flown in parallel per collection (16 episodes per iteration)
v_xy: 680.0             # m/s, Mach 2
v_z: 150.0              # m/s -> t_f = 100 s
z0: 15000.0             # m
dt: 2.0                 # s -> 50 decisions
substeps: 1
u_max: 0.02             # rad/s^2
load_factor_max: 3.0    # g -> 0.043 rad/s yaw-rate bound
space_x: 105000.0
space_y: 75000.0
space_z: 30000.0
start_x: [5000.0, 35000.0]
start_y: [15000.0, 60000.0]
heading_deg: [-60.0, 60.0]
target_x: [30000.0, 100000.0]
target_y: [5000.0, 70000.0]
min_path_frac: 0.75
reach_margin: 2000.0
min_start_separation: 3000.0
min_target_separation: 3000.0
launch_clear_m: 1000.0    # straight launch tracks stay 1 km apart ...
launch_clear_s: 10.0      # ... for 10 s: no launch onto an unavoidable collision course
collision_radius: 500.0
neighbors: 3
neighbor_scale: 20000.0
wind_cue: true
arc_features: true
# Onboard safety layers of the classical law on every action of a learned policy (each aircraft on its
# own observation). The recipe keeps the geofence only: the actors do not learn the boundary from r_a
# (38-40 of 1200 aircraft out), and the geofence takes that to 0 at a small cost in hits (99.42-99.75%
# against 99.92-100%), where the escape reflex and separation layer, reactive, cost 2-4% (docs/results.md)
shield: true
shield_fence_m: 500.0     # m; each layer of the shield, 0 = off. 500 m: the recovery after the held action is
shield_fence_s: 60.0      # checked ahead up to t_f, so the margin covers only gusts; 60 s (a 150 deg turn) sees a corner
# coming, where 40 s led one aircraft into the south-west corner (docs/results.md)
shield_escape_m: 0.0
shield_sep_m: 0.0
shield_dc_m: 0.0          # look-ahead deconfliction (m, 0 = off) over shield_dc_s (s): off, it cuts the pairs to
shield_dc_s: 20.0         # 4-8 per 100 rounds but costs 1-2.5% of hits (docs/results.md)
# Planner switch (m, 0 = off) over shield_switch_s (s, up to t_f): where the actor's action, then the classical law,
# comes within shield_switch_m of a neighbour flying the law to its own target, the classical planner (its conflicts
# kept on the side the nominal paths pass) flies that step. 1000 m with the latch below: over the same three seeds' actors
# 800 m left 1-2 pairs per 100 rounds of the paper's test, 1000 m none (docs/results.md). In flight and evaluation only
# (shield_switch_train=true: in training too, 1299-1334 s for the 12000 episodes against 618-631 s, and on three seeds no
# gain beyond the seed spread: docs/results.md)
shield_switch_m: 1000.0
shield_switch_s: 100.0
shield_switch_train: false
shield_switch_latch: true # an aircraft the switch flew once stays with the planner to t_f. Handed back to the actor, 8 of
# seed 0's 10 misses had been switched (99.17-99.58% hits on three seeds); latched, 99.50-99.67% (docs/results.md)
shield_compile: true      # torch.compile the switch's predictor step: 3.5x faster decisions on CPU (benchmarks/switch_predictor.py),
# the same plans to float rounding; a one-off compile per process, up to 2-3 minutes with a cold cache (eager,
# with a warning, where it fails)
shield_neighbors: -1      # the switch sees every other aircraft of the cluster on its datalink (the actors: the 3 nearest):
# 0 colliding pairs on the three seeds, where the 3 nearest left 2-4 (docs/results.md)
neighbor_intent: true     # each neighbour's target and callsign order on the datalink, for the shield only (the actors
# and critics read the observation before them): the switch predicts a neighbour to t_f, not only on its current turn
conflict_features: false  # per-neighbour closest-approach features (tried: no fewer collisions, docs/results.md)
conflict_scale: 2000.0
conflict_horizon_s: 20.0
edge_features: false
edge_scale: 10000.0
record: false
compile: false
