"""Trace the colliding pairs and the misses of a checkpoint flown with its onboard shield (the planner
switch included) on the paper's test: for each pair that came within the collision radius, when, and at
which decisions each aircraft was switched to the planner; for each miss over 5 km, the same.

    python docs/scripts/switch_trace.py outputs/results8/seed2 [shield_switch_latch=true ...]

Arguments after the checkpoint override the checkpoint's env fields (YAML values).
"""
import sys
from dataclasses import asdict

import numpy as np
import torch
import yaml
from torchrl.envs.utils import ExplorationType, set_exploration_type

from glider_torchrl.config import EnvConfig
from glider_torchrl.env import GliderClusterEnv
from glider_torchrl.evaluate import load_actors
from glider_torchrl.models import OBS

SEED = 2024

if __name__ == "__main__":
    actor, payload = load_actors(sys.argv[1])
    overrides = {k: yaml.safe_load(v) for k, _, v in (a.partition("=") for a in sys.argv[2:])}
    env_d = asdict(EnvConfig()) | dict(payload["env"]) | overrides | {"clusters": 100, "record": True}
    env = GliderClusterEnv(env_d, {}, {}, seed=SEED)  # the paper's test scenarios, the checkpoint's shield
    law, flags = env._shield, []
    law.debug = {}
    shield = law.shield

    def recording_shield(obs, a, *rest):  # the env's own shield call, with its switch decisions kept
        out = shield(obs, a, *rest)
        flags.append(law.debug.get("switch", torch.zeros_like(a, dtype=torch.bool)).clone())
        return out

    law.shield = recording_shield
    env.set_seed(SEED)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        env.rollout(env.max_steps, actor, break_when_any_done=False)
    tr = env.trajectory()
    pos, tgt = tr["position"][..., :2].numpy(), tr["target"].numpy()  # [T+1, B, N, 2], [B, N, 2]
    sw = torch.stack(flags).numpy()  # [T, B, N]
    dt, radius = env.cfg.dt, env.cfg.collision_radius
    miss = np.hypot(*(pos[-1] - tgt).transpose(2, 0, 1))
    T1, B, N, _ = pos.shape
    for b in range(B):
        for i in range(N):
            for j in range(i + 1, N):
                rel = pos[:, b, j] - pos[:, b, i]
                d0, dd = rel[:-1], rel[1:] - rel[:-1]
                s = np.clip(-(d0 * dd).sum(-1) / np.maximum((dd * dd).sum(-1), 1e-6), 0, 1)
                c = np.hypot(*(d0 + s[:, None] * dd).T)  # closest approach within each step
                if c.min() < radius:
                    t = int(c.argmin())
                    print(f"round {b} pair {i},{j}: {c.min():.0f} m in the step ending at {dt * (t + 1):.0f} s; "
                          f"switched at decisions {np.nonzero(sw[:, b, i])[0].tolist()} / {np.nonzero(sw[:, b, j])[0].tolist()}; "
                          f"misses {miss[b, i] / 1e3:.2f} / {miss[b, j] / 1e3:.2f} km")
    for b, i in np.argwhere(miss > 5000):
        print(f"round {b} aircraft {i}: miss {miss[b, i] / 1e3:.1f} km; switched at decisions {np.nonzero(sw[:, b, i])[0].tolist()}")
