"""The classical baselines at any cluster size, eager, one JSON line per run: what `python evaluate.py
policy=baseline baseline=NAME agents=N seed=S` flies (the same scenarios), without its figures and latency.

    python docs/scripts/planner_density.py --agents 48 --baseline dense [--rounds 100] [--seed 2024]
    python docs/scripts/planner_density.py --agents 48 --gains '{"avoid_horizon_s": 60}'   (gains over NAME's)
    python docs/scripts/planner_density.py --agents 24 --reflexes '{"escape_m": 0, "sep_m": 0}'   (reflexes over NAME's)

Also prints, for each aircraft that came within the collision radius, the decision at which it first did and
its distance to its target then (km).
"""

import argparse
import json
import time
from dataclasses import replace

import torch
from torchrl.envs import TransformedEnv

from glider_torchrl.env import GliderClusterEnv
from glider_torchrl.env.metrics import fly_rounds, rollout_metrics
from glider_torchrl.guidance import ClassicalPolicy, ReflexGains
from glider_torchrl.guidance.gains import BASELINE_REFLEXES
from glider_torchrl.guidance.policy import BASELINES

KEYS = (
    "mean_miss_km",
    "hit_rate",
    "tail_share",
    "body_mean_km",
    "collisions",
    "out_of_area",
    "min_separation_km",
    "closest_approach_p1_km",
    "closest_approach_p5_km",
    "closest_approach_median_km",
)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--agents", type=int, default=48)
    p.add_argument("--rounds", type=int, default=100)
    p.add_argument("--seed", type=int, default=2024)
    p.add_argument("--area-scale", type=float, default=1.0, help="env.area_scale: the task space stretched across")
    p.add_argument("--baseline", default="planner", choices=sorted(BASELINES))
    p.add_argument("--gains", default="{}", help="JSON: PlannerGains fields over the baseline's")
    p.add_argument("--reflexes", default="{}", help="JSON: ReflexGains fields over the defaults")
    a = p.parse_args()
    torch.set_num_threads(1)
    env = TransformedEnv(
        GliderClusterEnv(
            {"clusters": a.rounds, "agents": a.agents, "neighbors": min(3, a.agents - 1), "area_scale": a.area_scale},
            {},
            {},
            seed=a.seed,
            datalink=True,
        )
    )
    gains = replace(BASELINES[a.baseline], **json.loads(a.gains))
    reflexes = replace(BASELINE_REFLEXES.get(a.baseline, ReflexGains()), **json.loads(a.reflexes))
    policy = ClassicalPolicy(env.base_env.layout, gains, reflexes, datalink=env.base_env.datalink)
    t0 = time.perf_counter()
    td = fly_rounds(env, policy, a.seed)  # what evaluate.py and the trainer fly
    m = rollout_metrics(td)
    print(
        json.dumps(
            {
                "agents": a.agents,
                "rounds": a.rounds,
                "seed": a.seed,
                "area_scale": a.area_scale,
                "baseline": a.baseline,
                "gains": json.loads(a.gains),
                "reflexes": json.loads(a.reflexes),
                "wall_s": round(time.perf_counter() - t0, 1),
                **{k: round(m[k], 4) if isinstance(m[k], float) else m[k] for k in KEYS},
            }
        ),
        flush=True,
    )
    info = td["next", "agents", "info"]
    close = info["min_separation_km"].squeeze(-1) < 0.5  # [B, T, N]: the running closest approach
    first = close.float().argmax(1)
    rows = [
        (int(b), int(i), int(first[b, i]) + 1, round(float(info["distance_km"][b, first[b, i], i, 0]), 1))
        for b, i in torch.nonzero(close.any(1))
    ]
    print("within the collision radius (round, aircraft, decision, km to target):", rows)


if __name__ == "__main__":
    main()
