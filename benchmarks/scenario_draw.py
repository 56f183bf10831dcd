"""Time to draw the scenarios of 100 clusters (`sim.scenario.sample`) as the cluster grows, against the paper's 12
aircraft in the same run, on one thread.

    python benchmarks/scenario_draw.py [--clusters 100] [--repeats 3]

Sizes: 12 (the reference), 24 and 48 in the paper's task space, 96 in it (the generator refuses: the message is
printed) and 96 with env.area_scale=2 (the density of 48). Each row is the best of `--repeats` draws of fresh
scenarios (seeds 0, 1, ...). Last line, one JSON object: {"clusters": .., "seconds": {"12": .., ..},
"density_per_1000km2": {..}, "relative_to_12": {..}, "refused": {"96": "<message>"}}.
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from glider_torchrl.checks import ConfigError
from glider_torchrl.sim import scenario
from glider_torchrl.sim.config import ScenarioConfig, WindConfig

SIZES = [("12", 12, 1.0), ("24", 24, 1.0), ("48", 48, 1.0), ("96", 96, 1.0), ("96@2", 96, 2.0)]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--clusters", type=int, default=100)
    p.add_argument("--repeats", type=int, default=3)
    a = p.parse_args()
    torch.set_num_threads(1)
    seconds, density, refused = {}, {}, {}
    for name, n, k in SIZES:
        cfg = ScenarioConfig(agents=n, area_scale=k).validate().laid_out()
        density[name] = round(cfg.density, 3)
        best = float("inf")
        for r in range(a.repeats):
            t0 = time.perf_counter()
            try:
                scenario.sample(cfg, WindConfig(), a.clusters, torch.Generator().manual_seed(r), "cpu")
            except ConfigError as e:
                refused[name] = str(e)
                break
            best = min(best, time.perf_counter() - t0)
        if name not in refused:
            seconds[name] = round(best, 3)
        print(
            f"{name:>5} aircraft: {density[name]:6.2f} per 1000 km^2, "
            + (f"{seconds[name]:.3f} s per {a.clusters} clusters" if name in seconds else "refused")
        )
    rel = {k: round(v / seconds["12"], 1) for k, v in seconds.items()}
    print(
        json.dumps(
            {
                "clusters": a.clusters,
                "seconds": seconds,
                "density_per_1000km2": density,
                "relative_to_12": rel,
                "refused": refused,
            }
        )
    )


if __name__ == "__main__":
    main()
