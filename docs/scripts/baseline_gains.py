"""The classical baseline's table of docs/results.md: its planner's gain sets on the paper's test (100 rounds
x 12 aircraft, gusty wind <= 30 m/s) under several evaluation seeds, one JSON line each.

    python docs/scripts/baseline_gains.py 2024 7 11
    python docs/scripts/baseline_gains.py 2024 7 11 --only "pass sense"

(--only SUBSTR keeps the gain sets whose name contains SUBSTR)
"""

import json
import sys

from torchrl.envs import TransformedEnv

from glider_torchrl.env import GliderClusterEnv
from glider_torchrl.env.metrics import fly_rounds, rollout_metrics
from glider_torchrl.guidance import ClassicalPolicy, PlannerGains, ReflexGains
from glider_torchrl.guidance.gains import OFF

# name: (planner gains, reflex gains)
GAINS = {
    "no avoidance": (PlannerGains(avoid_m=0), OFF),
    "defaults without the separation layer": (PlannerGains(), ReflexGains(sep_m=0)),
    "defaults": (PlannerGains(), ReflexGains()),
    # shared intent (the datalink): neighbours flown on this law to their own targets, to t_f
    "intent to t_f": (PlannerGains(intent=True, avoid_horizon_s=100), ReflexGains()),
    "intent to t_f, pass sense": (PlannerGains(intent=True, avoid_horizon_s=100, sense=True), ReflexGains()),
    # the planner that the latched switch (onboard.switch_m=1000) hands an aircraft to
    "intent to t_f, pass sense, 1 km": (
        PlannerGains(avoid_m=1000, intent=True, avoid_horizon_s=100, sense=True),
        ReflexGains(),
    ),
}

if __name__ == "__main__":
    args = sys.argv[1:]
    only = ""
    if "--only" in args:
        only = args[args.index("--only") + 1]
        args = args[: args.index("--only")]
    for seed in map(int, args or ["2024"]):
        env = TransformedEnv(GliderClusterEnv({"clusters": 100}, {}, {}, seed=seed, datalink=True))  # the paper's test
        for name, (planner, reflexes) in GAINS.items():
            if only not in name:
                continue
            policy = ClassicalPolicy(env.base_env.layout, planner, reflexes, datalink=env.base_env.datalink)
            td = fly_rounds(env, policy, seed)
            m = rollout_metrics(td)
            print(
                json.dumps(
                    {
                        "seed": seed,
                        "gains": name,
                        **{
                            k: m[k]
                            for k in (
                                "mean_miss_km",
                                "max_miss_km",
                                "hit_rate",
                                "collisions",
                                "out_of_area",
                                "min_separation_km",
                            )
                        },
                    }
                ),
                flush=True,
            )
