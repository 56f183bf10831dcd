"""How far the classical law's path (no avoidance), carried forward from an actor's state, lies from
the actor's own path: the error of the planner switch's prediction of a learned neighbour. Flies the
actors on the paper's first 30 scenarios; at t0 = 10, 30, 50, 70 s copies the env and flies both
from there.

    python docs/scripts/law_prediction_error.py outputs/results7/seed0
"""
import copy
import sys
from dataclasses import asdict

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from glider_torchrl.baseline import make_baseline_policy
from glider_torchrl.config import EnvConfig
from glider_torchrl.env import GliderClusterEnv
from glider_torchrl.evaluate import load_actors

if __name__ == "__main__":
    actor, payload = load_actors(sys.argv[1])
    env = GliderClusterEnv(asdict(EnvConfig()) | dict(payload["env"]) | {"clusters": 30, "shield": False}, {}, {},
                           seed=2024)
    law = make_baseline_policy(env, avoid_m=0, escape_m=0, sep_m=0)
    env.set_seed(2024)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.reset()
        for t in range(env.max_steps):
            if t * env.cfg.dt in (10, 30, 50, 70):
                paths = {}
                for name, policy in (("law", law), ("actor", actor)):
                    e2, td2, xs = copy.deepcopy(env), td.clone(), []
                    for _ in range(15):
                        td2 = e2.step(policy(td2)).get("next")
                        xs.append(torch.stack([e2.x, e2.y], -1))
                    paths[name] = torch.stack(xs)
                err = (paths["law"] - paths["actor"]).norm(dim=-1)  # m, [15, B, N]
                print(f"from t = {t * env.cfg.dt:.0f} s, +10 / +20 / +30 s: median "
                      f"{[round(float(err[h].median())) for h in (4, 9, 14)]} m, 90th percentile "
                      f"{[round(float(err[h].quantile(0.9))) for h in (4, 9, 14)]} m")
            td = env.step(actor(td)).get("next")
