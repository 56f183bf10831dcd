"""Cost of one onboard target allocation (glider_torchrl.mission): the launch assignment of a 12-aircraft
cluster, and of 256 clusters at once, as the env's TargetAllocation layer runs it (every aircraft solves its
own copy: N problems per cluster), beside one env step of the same clusters as the reference, timed in the
same run. Also the in-flight solve (dynamic), and its two parts: the batched cost matrices and scipy's
linear_sum_assignment over the problems.

    python benchmarks/allocation.py [--clusters 1 256] [--repeats 20] [--threads 1]

Each figure is the median over --repeats calls (ms, time.perf_counter) on launch broadcasts of the paper's test
(gusty wind up to 30 m/s). Last line, JSON: {"allocation_ms": {"1": .., "256": ..}, "in_flight_ms": {...},
"env_step_ms": {...}, "parts_ms": {"256": {"cost": .., "lsa": ..}}, ...}
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch

from glider_torchrl.env import GliderClusterEnv
from glider_torchrl.mission.allocation import solve, unary_costs
from glider_torchrl.onboard.stack import OnboardConfig, allocation


def median_ms(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1000.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--clusters", type=int, nargs="+", default=[1, 256])
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    onboard = OnboardConfig()
    out = {
        "agents": 12,
        "threads": args.threads,
        "repeats": args.repeats,
        "allocation_ms": {},
        "in_flight_ms": {},
        "env_step_ms": {},
        "parts_ms": {},
        "problems": {},
    }
    for B in args.clusters:
        env = GliderClusterEnv({"clusters": B, "assignment": "dynamic"}, {"mode": "gusty", "max": 30.0}, seed=2024)
        layer = allocation(env, onboard)[0]
        td = env.reset()
        mission = td["agents", "mission"]
        out["allocation_ms"][str(B)] = median_ms(lambda: layer.decide(mission), args.repeats)
        out["in_flight_ms"][str(B)] = median_ms(lambda: layer.decide(mission, in_flight=True), args.repeats)
        action = td.clone().set(("agents", "action"), torch.zeros(B, 12, 1))
        out["env_step_ms"][str(B)] = median_ms(lambda: env.step(action.clone()), args.repeats)
        env.load_scenario(env.sample_scenario())  # the steps above moved it on
        m = env.mission.mission(mission.reshape(B * 12, -1))
        c, U = unary_costs(m, env.cfg, 30.0, 5.0)
        out["parts_ms"][str(B)] = {
            "cost": median_ms(lambda: unary_costs(m, env.cfg, 30.0, 5.0), args.repeats),
            "lsa": median_ms(lambda: solve(c, U, m["lost"], m["target"]), args.repeats),
        }
        out["problems"][str(B)] = B * 12
        print(
            f"{B} clusters ({B * 12} copies): allocation {out['allocation_ms'][str(B)]:.2f} ms, in flight "
            f"{out['in_flight_ms'][str(B)]:.2f} ms, env step {out['env_step_ms'][str(B)]:.2f} ms"
        )
    print(json.dumps(out))


if __name__ == "__main__":
    main()
