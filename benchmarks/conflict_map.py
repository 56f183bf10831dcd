"""Cost of the planner's conflict map (guidance.conflict_map) per cluster decision, batched over B clusters,
on one thread: the accurate map (35 turn-ons to t_f, every other aircraft flying the law to its target, the
pass sense) eager as the reference, against the same compiled and against a cheaper map (13 turn-ons, 30 s),
eager and compiled, in the same run. The maps are compared with the reference: the share of (aircraft,
plan) entries whose conflict/clear verdict agrees.

    python benchmarks/conflict_map.py [--clusters 16] [--decisions 6]

Last line, JSON: {"clusters": B, "ms_per_cluster_decision": {"full_eager": .., "full_compiled": ..,
"coarse_eager": .., "coarse_compiled": ..}, "full_compiled_max_abs_diff": .., "coarse_verdict_agreement": ..}
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from glider_torchrl.env import GliderClusterEnv
from glider_torchrl.env.decoded import decode
from glider_torchrl.guidance.conflict_map import ConflictMap
from glider_torchrl.guidance.gains import PlannerGains
from glider_torchrl.keys import LINK, OWN

FULL = PlannerGains(avoid_m=1000.0, avoid_horizon_s=100.0, intent=True, sense=True)
# 25 deg steps over +-150 deg (13 plans), 30 s ahead
COARSE = PlannerGains(
    turn_step_deg=25.0, max_turn_deg=150.0, avoid_m=1000.0, avoid_horizon_s=30.0, intent=True, sense=True
)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--clusters", type=int, default=16)
    p.add_argument("--decisions", type=int, default=6)
    args = p.parse_args()
    torch.set_num_threads(1)
    env = GliderClusterEnv({"clusters": args.clusters}, seed=0, datalink=True)
    maps = {
        "full_eager": ConflictMap(env.layout, env.datalink, FULL),
        "full_compiled": ConflictMap(env.layout, env.datalink, FULL, compile=True),
        "coarse_eager": ConflictMap(env.layout, env.datalink, COARSE),
        "coarse_compiled": ConflictMap(env.layout, env.datalink, COARSE, compile=True),
    }
    states, td = [], env.reset()
    g = torch.Generator().manual_seed(0)
    for _ in range(args.decisions):  # states along an episode of random actions
        states.append((td["agents", "observation"].clone(), td["agents", "datalink"].clone()))
        td["agents", "action"] = (torch.rand(args.clusters, env.n_agents, 1, generator=g) * 2 - 1) * 0.5
        _, td = env.step_and_maybe_reset(td)
    ms, out = {}, {}
    for name, m in maps.items():

        def mapped(o, d, m=m):  # the step's decode, then the map
            v = decode(env.layout, env.datalink, o, d)
            return m.conflict_map(v[OWN], v[LINK])

        mapped(*states[0])  # warm-up (the compile)
        t0 = time.perf_counter()
        out[name] = [mapped(o, d) for o, d in states]  # with the decode of the step
        ms[name] = round((time.perf_counter() - t0) / len(states) / args.clusters * 1e3, 2)
    ref = torch.stack(out["full_eager"])
    diff = float((torch.stack(out["full_compiled"]) - ref).abs().max())
    # the coarse map's plans are a subset of headings: compare each aircraft's "some plan clear / all clear"
    coarse = torch.stack(out["coarse_eager"])[..., : maps["coarse_eager"].plans]  # the depths (then the regrets)
    agree = float(((coarse > 0).all(-1) == (ref[..., : maps["full_eager"].plans] > 0).all(-1)).float().mean())
    print(f"{'map':16s} {'ms per cluster decision':>24s}")
    for name, v in ms.items():
        print(f"{name:16s} {v:24.2f}")
    print(
        json.dumps(
            {
                "clusters": args.clusters,
                "ms_per_cluster_decision": ms,
                "full_compiled_max_abs_diff": diff,
                "coarse_verdict_agreement": agree,
                "plans": {"full": maps["full_eager"].plans, "coarse": maps["coarse_eager"].plans},
            }
        )
    )


if __name__ == "__main__":
    main()
