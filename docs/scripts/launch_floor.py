"""The launch floor: per size, the pairs of a draw of launches that no policy can keep 0.5 km apart
(sim.evasion.best_miss: the best of both aircraft's full-rate turns or straight flight, Merz 1973), under the
launch rule as configured; and how many the straight-track rule alone (env.launch_clear_m / _s) refuses.

    python docs/scripts/launch_floor.py [--sizes 12 24 48 96] [--rounds 100] [--seed 2024] [--horizon 30]

96 flies in a space twice as wide (env.area_scale=2), at 48's density. Prints one line per size and a JSON line.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace

import torch

from glider_torchrl.env import GliderClusterEnv
from glider_torchrl.sim.config import ScenarioConfig
from glider_torchrl.sim.evasion import best_miss


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[12, 24, 48, 96])
    p.add_argument("--rounds", type=int, default=100)
    p.add_argument("--seed", type=int, default=2024)
    p.add_argument("--horizon", type=float, default=30.0)
    args = p.parse_args()
    out = {}
    for n in args.sizes:
        row = {}
        for rule, clear_m in (("launch rule", None), ("no straight-track rule", 0.0)):
            cfg = ScenarioConfig(agents=n, clusters=args.rounds, area_scale=2.0 if n > 48 else 1.0)
            if clear_m is not None:
                cfg = replace(cfg, launch_clear_m=clear_m)
            env = GliderClusterEnv(cfg, seed=args.seed)  # the draw evaluate.py flies under this seed
            env.set_seed(args.seed)
            scn = env.sample_scenario()
            m = best_miss(scn["x0"].double(), scn["y0"].double(), scn["phi0"].double(), env.cfg, horizon_s=args.horizon)
            pairs = torch.triu(m < env.cfg.collision_radius, diagonal=1)
            row[rule] = {
                "floor_pairs": int(pairs.sum()),
                "rounds_with_one": int(pairs.any(-1).any(-1).sum()),
                "least_best_miss_km": round(float(m.amin()) / 1000, 3),
            }
        out[n] = row
        print(n, json.dumps(row))
    print(json.dumps({"launch_floor": out, "rounds": args.rounds, "seed": args.seed, "horizon_s": args.horizon}))


if __name__ == "__main__":
    main()
