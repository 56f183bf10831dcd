"""Cost of the onboard planner switch per decision: eager against compiled (`onboard.compile=true`).

    python benchmarks/switch_predictor.py [--clusters 16] [--episodes 2] [--threads 0]

The default scenario (12 aircraft, gusty wind up to 30 m/s), B = --clusters clusters (16: one training
collection), the switch reading the cluster's datalink. Two streams of actions, each flown for --episodes
episodes of 50 decisions from the same scenarios:
- `law`: the classical law's own actions (avoidance off), traffic like that of trained actors, where a few
  percent of the aircraft are in predicted conflict;
- `random`: uniform actions in [-1, 1], a worst case: many aircraft in conflict, so the switch's second
  stage (the whole predictor) runs for many of them.
Each stream is flown on the eager switch's actions; at every decision the eager and the compiled switch
(its compiles fall in an untimed warm-up episode of each stream) act on the same observation, datalink and
action, each timed with time.perf_counter. The actions on which they differ (by more than 1e-5: float
rounding that flips a near-tie between two plans) are counted. Last line, one JSON object:
    {"clusters": 16, "law": {"eager_ms": .., "compiled_ms": .., "speedup": .., "differing_actions": ..,
     "actions": ..}, "random": {..}}
with ms the mean time of one switch call for all B x 12 aircraft.
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from glider_torchrl.env import GliderClusterEnv
from glider_torchrl.guidance import ClassicalPolicy, PlannerGains
from glider_torchrl.guidance.gains import OFF
from glider_torchrl.onboard import OnboardConfig, PlannerSwitch

ACTION, LATCH = ("agents", "action"), ("agents", "switched")


def fly(clusters, eager, fused, actions_of, episodes: int, seed: int) -> dict:
    env = GliderClusterEnv({"clusters": clusters}, seed=seed, datalink=True)
    t_e, t_c, n, differ = 0.0, 0.0, 0, 0
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for _ in range(episodes):
            td = env.reset()
            latch = torch.zeros(clusters, env.n_agents, 1, dtype=torch.bool)
            for _ in range(env.max_steps):
                td.set(ACTION, actions_of(td, gen).unsqueeze(-1))
                td.set(LATCH, latch)
                t0 = time.perf_counter()
                out_e = eager(td.clone())
                t1 = time.perf_counter()
                out_c = fused(td.clone())
                t2 = time.perf_counter()
                t_e, t_c, n = t_e + t1 - t0, t_c + t2 - t1, n + 1
                differ += int(((out_e[ACTION] - out_c[ACTION]).abs() > 1e-5).sum())
                latch = latch | out_e["agents", "switch_active"]
                td.set(ACTION, out_e[ACTION])
                _, td = env.step_and_maybe_reset(td)
    return {
        "eager_ms": round(1e3 * t_e / n, 2),
        "compiled_ms": round(1e3 * t_c / n, 2),
        "speedup": round(t_e / t_c, 2),
        "differing_actions": differ,
        "actions": n * clusters * env.n_agents,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--clusters", type=int, default=16)
    p.add_argument("--episodes", type=int, default=2)
    p.add_argument("--threads", type=int, default=0)
    args = p.parse_args()
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    env = GliderClusterEnv({"clusters": args.clusters}, seed=0, datalink=True)
    o = OnboardConfig()
    eager = PlannerSwitch(env.layout, env.datalink, o.switch_m, o.switch_s)
    fused = PlannerSwitch(env.layout, env.datalink, o.switch_m, o.switch_s, compile=True)
    plain = ClassicalPolicy(env.layout, PlannerGains(avoid_m=0.0), OFF)
    streams = {
        "law": lambda td, gen: plain.act(td["agents", "observation"]),
        "random": lambda td, gen: torch.rand(td["agents", "observation"].shape[:-1], generator=gen) * 2 - 1,
    }
    for actions_of in streams.values():  # warm-up: the compiles of both stages, at the shapes these streams meet
        fly(args.clusters, eager, fused, actions_of, 1, seed=99)
    result = {"clusters": args.clusters}
    print(f"{'actions':8s} {'eager ms':>9s} {'compiled ms':>12s} {'speedup':>8s} {'differing actions':>18s}")
    for name, actions_of in streams.items():
        r = result[name] = fly(args.clusters, eager, fused, actions_of, args.episodes, seed=1)
        print(
            f"{name:8s} {r['eager_ms']:9.2f} {r['compiled_ms']:12.2f} {r['speedup']:8.2f} "
            f"{r['differing_actions']:>8d} of {r['actions']}"
        )
    if not fused.planner.compiled:
        raise SystemExit("the compiled predictor fell back to eager mode")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
