"""Latency of one cluster decision on one CPU thread: the actor network alone, each onboard layer, and the
whole onboard stack (the conflict map where the actors read one, the actor, then the planner switch, then the
geofence), for a checkpoint's actors in the default flight, on the observations and datalink of real states of
the paper's test (not random ones).

    python benchmarks/onboard_latency.py [--checkpoint RUN_DIR|actors.pt] [--states 50] [--repeats 20]

The states are those the flight visits (the first --states decisions of round 0..); each part is timed
over them (median of --repeats passes, each over all states, time.perf_counter). The reference is the
actor alone, in the same run. Last line, JSON: {"ms_per_cluster_decision": {"actor": .., "geofence": ..,
"switch_eager": .., "switch_compiled": .., ["conflict_map_compiled": ..,] "stack_compiled": ..},
"stack_over_actor": ..}
"""
from __future__ import annotations

import argparse
import json
import statistics
import time
from dataclasses import replace

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from glider_torchrl.cli import REFERENCE
from glider_torchrl.config import EnvConfig
from glider_torchrl.env import GliderClusterEnv
from glider_torchrl.eval.evaluate import load_actors
from glider_torchrl.env.decoded import Decode
from glider_torchrl.guidance.conflict_map import ConflictMap
from glider_torchrl.keys import DATALINK, LATCH, MAP, NEIGHBOR_INDEX, OBS
from glider_torchrl.guidance.policy import BASELINES
from glider_torchrl.safety import Geofence, PlannerSwitch, flight_stack
from glider_torchrl.safety.stack import same_gains


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--states", type=int, default=50)
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--checkpoint", default=str(REFERENCE))
    args = p.parse_args()
    torch.set_num_threads(1)
    actor, payload = load_actors(args.checkpoint)
    cfg = EnvConfig(**payload["env"])
    reads_map = int(payload["actor"].get("map_plans", 0)) > 0
    env = flight_stack(GliderClusterEnv(replace(cfg.scenario(), clusters=1), seed=2024, datalink=True),
                       replace(cfg.onboard(), shield_compile=False, conflict_map=reads_map))
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        states = env.rollout(args.states, actor, break_when_any_done=False)  # [1, T]: the visited states
    # what an aircraft has at each decision (the decoded view is rebuilt inside each timed part, once)
    tds = [states[:, t].select(OBS, DATALINK, NEIGHBOR_INDEX, LATCH, *([MAP] if reads_map else [])).clone()
           for t in range(states.shape[1])]
    base = env.base_env
    fence = Geofence(base.layout, cfg.shield_fence_m, cfg.shield_fence_s)
    eager = PlannerSwitch(base.layout, base.datalink, cfg.shield_switch_m, cfg.shield_switch_s)
    fused = PlannerSwitch(base.layout, base.datalink, cfg.shield_switch_m, cfg.shield_switch_s, compile=True)
    cmap = ConflictMap(base.layout, base.datalink, BASELINES["planner"], compile=True) if reads_map else None
    # in the stack the switch takes the planner's choice from the map the actors read (safety.stack.flight_stack)
    stacked = PlannerSwitch(base.layout, base.datalink, cfg.shield_switch_m, cfg.shield_switch_s, compile=True,
                            read_map=reads_map and same_gains(cfg.onboard()))
    dec = Decode(base.layout, base.datalink)
    features = (lambda td: cmap(dec(td))) if reads_map else dec  # noqa: E731
    parts = {
        "actor": lambda td: actor(td),
        "geofence": lambda td: fence(actor(dec(td))),
        "switch_eager": lambda td: eager(actor(dec(td))),
        "switch_compiled": lambda td: fused(actor(dec(td))),
        **({"conflict_map_compiled": lambda td: cmap(dec(td))} if reads_map else {}),
        "stack_compiled": lambda td: fence(stacked(actor(features(td)))),
    }
    ms = {}
    with torch.no_grad():
        for name, fn in parts.items():
            for td in tds[:3]:
                fn(td.clone())  # warm-up (and the compile)
            passes = []
            for _ in range(args.repeats):
                batch = [td.clone() for td in tds]
                t0 = time.perf_counter()
                for td in batch:
                    fn(td)
                passes.append((time.perf_counter() - t0) / len(batch) * 1e3)
            ms[name] = round(statistics.median(passes), 3)
    print(f"{'part':16s} {'ms per cluster decision':>24s}")
    for name, v in ms.items():
        print(f"{name:16s} {v:24.3f}")
    print(json.dumps({"ms_per_cluster_decision": ms, "stack_over_actor": round(ms["stack_compiled"] / ms["actor"], 1),
                      "states": len(tds), "threads": 1}))


if __name__ == "__main__":
    main()
