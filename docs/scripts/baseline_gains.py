"""The classical baseline's separation table of docs/results.md: five gain sets on the paper's test
(100 rounds x 12 aircraft, gusty wind <= 30 m/s) under several evaluation seeds, one JSON line each.

    python docs/scripts/baseline_gains.py 2024 7 11 13 17 19
    python docs/scripts/baseline_gains.py 2024 7 11 --only intent

(the env carries env.neighbor_intent, which only the "intent" gain sets read; --only SUBSTR keeps the gain
sets whose name contains SUBSTR)
"""
import json
import sys

import torch

from glider_torchrl.baseline import make_baseline_policy
from glider_torchrl.env import GliderClusterEnv
from glider_torchrl.metrics import rollout_metrics

GAINS = {
    "no avoidance": dict(avoid_m=0, escape_m=0, sep_m=0),
    "earlier defaults": dict(avoid_m=500, avoid_grow=0.5, w_avoid=50, avoid_horizon_s=6, escape_m=0,
                             boundary_m=1500, w_boundary=5, sep_m=0),
    "defaults without the separation layer": dict(sep_m=0),
    "defaults": {},
    "no avoidance, look-ahead deconfliction 0.8 km / 20 s": dict(avoid_m=0, escape_m=0, sep_m=0, dc_m=800),
    # shared intent (env.neighbor_intent): neighbours flown on this law to their own targets, to t_f
    "intent to t_f": dict(avoid_intent=1, avoid_horizon_s=100),
    "intent to t_f, pass sense": dict(avoid_intent=1, avoid_horizon_s=100, avoid_sense=1),
    # the planner that the latched switch (env.shield_switch_m=1000) hands an aircraft to
    "intent to t_f, pass sense, 1 km": dict(avoid_m=1000, avoid_intent=1, avoid_horizon_s=100, avoid_sense=1),
    "intent to t_f, right of way to less excess": dict(avoid_intent=1, avoid_horizon_s=100, avoid_priority=1),
    "intent to t_f, right of way to the lower callsign": dict(avoid_intent=1, avoid_horizon_s=100, avoid_priority=2),
}

if __name__ == "__main__":
    args = sys.argv[1:]
    only = ""
    if "--only" in args:
        only = args[args.index("--only") + 1]
        args = args[:args.index("--only")]
    for seed in map(int, args or ["2024"]):
        env = GliderClusterEnv({"clusters": 100, "neighbor_intent": True}, {}, {}, seed=seed)  # the paper's test
        for name, gains in GAINS.items():
            if only not in name:
                continue
            env.set_seed(seed)
            with torch.no_grad():
                td = env.rollout(env.max_steps, make_baseline_policy(env, **gains), break_when_any_done=False)
            m = rollout_metrics(td)
            print(json.dumps({"seed": seed, "gains": name, **{k: m[k] for k in (
                "mean_miss_km", "max_miss_km", "hit_rate", "collisions", "out_of_area", "min_separation_km")}}),
                flush=True)
