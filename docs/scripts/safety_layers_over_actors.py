"""The table "safety layers over trained actors" of docs/results.md: trained actors flown on the paper's
test (100 rounds x 12 aircraft, gusty wind <= 30 m/s, seed 2024) under three kinds of onboard safety
layer, each aircraft on its own observation, one JSON line each:

- "actor": the actor alone;
- "shield <gains>": the classical law's escape reflex, separation layer, look-ahead deconfliction and
  geofence (`RangeExcessGuidance.shield`) with these gains on every action;
- "switch <gains> hold H": runtime assurance: when those layers would override an aircraft's action,
  that aircraft flies the whole classical law (planner and layers) for the next H decisions.

    python docs/scripts/safety_layers_over_actors.py outputs/results3/nb_seed0 [--no-switch]
    python docs/scripts/safety_layers_over_actors.py models/reference --no-switch
    python docs/scripts/safety_layers_over_actors.py outputs/results7/seed0 --no-switch --only "planner switch"

(the env carries env.neighbor_intent, which the planner switch reads; actors trained without it read the
observation before those features, so any checkpoint flies here; --only SUBSTR keeps the rows whose name
contains SUBSTR)

(the switches run the classical law's planner every decision: about 3 minutes each on 2 cores)
"""
import json
import sys
import time

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from glider_torchrl.baseline import RangeExcessGuidance
from glider_torchrl.env import GliderClusterEnv
from glider_torchrl.evaluate import load_actors, with_shield
from glider_torchrl.metrics import rollout_metrics
from glider_torchrl.models import OBS

SEED = 2024
PLANNER_SWITCH = {"escape_m": 0, "sep_m": 0, "fence_m": 500, "fence_s": 60, "switch": 1, "avoid_m": 800,
                  "avoid_horizon_s": 100, "avoid_intent": 1, "avoid_sense": 1}
SHIELDS = {"escape reflex and separation layer (the law's)": {}, "separation layer off": {"sep_m": 0},
           "escape reflex off": {"escape_m": 0}, "sep_m 600, give way": {"sep_m": 600, "sep_give_way": 1},
           "geofence only (the recipe's: 0.5 km, 60 s)": {"escape_m": 0, "sep_m": 0, "fence_m": 500, "fence_s": 60},
           "all three (the law's layers and the recipe's geofence)": {"fence_m": 500, "fence_s": 60},
           "look-ahead deconfliction 0.8 km / 20 s and the recipe's geofence":
               {"escape_m": 0, "sep_m": 0, "dc_m": 800, "fence_m": 500, "fence_s": 60},
           "look-ahead deconfliction 0.6 km / 20 s and the recipe's geofence":
               {"escape_m": 0, "sep_m": 0, "dc_m": 600, "fence_m": 500, "fence_s": 60},
           # the planner switch (env.shield_switch_m): the actor's action, then the law, checked against the
           # neighbours to t_f; in conflict the classical planner's plan flies that step
           "planner switch 0.8 km to t_f (intent, pass sense: the recipe's) and the recipe's geofence": PLANNER_SWITCH,
           "planner switch 0.8 km to t_f, intent, no pass sense": PLANNER_SWITCH | {"avoid_sense": 0},
           "planner switch 0.8 km / 20 s, neighbours on their yaw rates (no intent)":
               PLANNER_SWITCH | {"avoid_intent": 0, "avoid_sense": 0, "avoid_horizon_s": 20},
           "planner switch 0.6 km to t_f": PLANNER_SWITCH | {"avoid_m": 600},
           "planner switch 1 km to t_f": PLANNER_SWITCH | {"avoid_m": 1000},
           "planner switch, intent, right of way to the lower callsign": PLANNER_SWITCH | {"avoid_priority": 2,
                                                                                            "avoid_sense": 0}}
SWITCHES = {"sep 1 km / 20 s, fence 2 km, hold 5": ({"sep_m": 1000, "sep_horizon_s": 20, "fence_m": 2000}, 5),
            "sep 0.8 km / 15 s, fence 1 km, hold 3": ({"sep_m": 800, "sep_horizon_s": 15, "fence_m": 1000}, 3)}


def switched(actor, detector, law, hold):
    left = {}

    def policy(td):
        td = actor(td)
        obs, a = td.get(OBS), td.get(("agents", "action")).squeeze(-1)
        trigger = (detector.shield(obs, a) - a).abs() > 1e-6  # the layers would override this aircraft
        n = left.get("n")
        n = torch.zeros_like(a) if n is None or n.shape != a.shape else n
        n = torch.where(trigger, torch.full_like(n, hold), (n - 1).clamp(min=0))
        left["n"] = n
        if bool((n > 0).any()):
            a = torch.where(n > 0, law(obs).squeeze(-1), a)
        td.set(("agents", "action"), a.unsqueeze(-1))
        return td
    return policy


if __name__ == "__main__":
    torch.set_num_threads(2)
    actor, _ = load_actors(sys.argv[1])
    env = GliderClusterEnv({"clusters": 100, "neighbor_intent": True}, {}, {}, seed=SEED)  # the paper's test scenarios
    only = sys.argv[sys.argv.index("--only") + 1] if "--only" in sys.argv else ""
    runs = {"actor": actor}
    runs.update({f"shield {k}": with_shield(actor, RangeExcessGuidance(env.cfg, env.layout, **g))
                 for k, g in SHIELDS.items()})
    runs = {k: v for k, v in runs.items() if only in k}
    law = RangeExcessGuidance(env.cfg, env.layout)
    if "--no-switch" not in sys.argv and not only:
        runs.update({f"switch {k}": switched(actor, RangeExcessGuidance(env.cfg, env.layout, **g), law, h)
                     for k, (g, h) in SWITCHES.items()})
    for name, policy in runs.items():
        env.set_seed(SEED)
        t0 = time.perf_counter()
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            td = env.rollout(env.max_steps, policy, break_when_any_done=False)
        m = rollout_metrics(td)
        print(json.dumps({"checkpoint": sys.argv[1], "layers": name, "seconds": round(time.perf_counter() - t0, 1),
                          **{k: m[k] for k in (
            "mean_miss_km", "max_miss_km", "hit_rate", "collisions", "out_of_area", "min_separation_km")}}),
            flush=True)
