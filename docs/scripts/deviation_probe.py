"""How much one decision's deviation from the planner moves the final miss: the signal a critic must resolve.

    python docs/scripts/deviation_probe.py [--rounds 20] [--seed 10000] [--delta 0.1] [--at 5 25 45]

The planner flies every aircraft (the untrained correction of teacher=planner: exactly the planner's decisions);
then, for each decision k of --at, the same scenarios again with every aircraft's action moved by +delta
(normalised yaw acceleration) at decision k alone. One JSON line per k: the mean change of the miss (km), its
mean absolute change, and the share of aircraft whose miss moved by more than 10 m. Where the planner replans
after the deviation, most of it is undone: that is the part of Q(s, a) the critic's action gradient reads.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace

from tensordict.nn import TensorDictModuleBase

from glider_torchrl.config import EnvConfig
from glider_torchrl.env.cluster import GliderClusterEnv
from glider_torchrl.env.reward import RewardConfig
from glider_torchrl.eval.evaluate import fly
from glider_torchrl.guidance.conflict_map import choice_action
from glider_torchrl.keys import ACTION, MAP
from glider_torchrl.onboard.stack import OnboardConfig, flight_stack
from glider_torchrl.sim.config import WindConfig


class Deviate(TensorDictModuleBase):
    """The planner's own action (from the map's choice), moved by `delta` at decision `at` (None: never)."""

    in_keys, out_keys = [MAP], [ACTION]

    def __init__(self, delta: float, at: int | None):
        super().__init__()
        self.delta, self.at, self.k = delta, at, 0

    def forward(self, td):
        a = choice_action(td.get(MAP))
        if self.k == self.at:
            a = (a + self.delta).clamp(-1.0, 1.0)
        self.k += 1
        td.set(ACTION, a.unsqueeze(-1))
        return td


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--rounds", type=int, default=20)
    p.add_argument("--seed", type=int, default=10_000)
    p.add_argument("--delta", type=float, default=0.1)
    p.add_argument("--at", type=int, nargs="+", default=[5, 25, 45])
    args = p.parse_args()
    scn = replace(EnvConfig().scenario(), clusters=args.rounds, record=True)
    onboard = OnboardConfig(conflict_map=True, planner_choice=True, switch_m=0.0)
    env = flight_stack(GliderClusterEnv(scn, WindConfig(), RewardConfig(), seed=args.seed, datalink=True), onboard)
    base = fly(env, Deviate(0.0, None), args.seed)[1]["miss_km"]
    for k in args.at:
        moved = fly(env, Deviate(args.delta, k), args.seed)[1]["miss_km"] - base
        print(
            json.dumps(
                {
                    "at_decision": k,
                    "delta": args.delta,
                    "mean_change_km": round(float(moved.mean()), 5),
                    "mean_abs_change_km": round(float(moved.abs().mean()), 5),
                    "median_abs_change_km": round(float(moved.abs().median()), 5),
                    "share_beyond_10m": round(float((moved.abs() > 0.01).float().mean()), 4),
                }
            )
        )


if __name__ == "__main__":
    main()
