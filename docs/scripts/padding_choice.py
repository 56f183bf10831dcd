"""The choice of what fills the neighbour slots a small cluster lacks (docs/results.md, "What was tried"): the
reference actors alone (geofence only) at N' = 2 and 3, with the farthest other repeated (the code's choice,
env.observation.nearest) or with an absent neighbour encoded 60 km behind at zero relative velocity (a patched
encoder, here only). 100 rounds of the paper's test each; one JSON line each.

usage: python docs/scripts/padding_choice.py
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import torch

import glider_torchrl.env.observation as observation
from glider_torchrl.config import EnvConfig, compose, to_object
from glider_torchrl.eval.evaluate import evaluate, load_actors
from glider_torchrl.onboard import OnboardConfig

RUN = "models/reference"
ABSENT = (
    ("neighbor_rel_pos", 2, (-3.0, 0.0)),
    ("neighbor_rel_vel", 2, (0.0, 0.0)),
    ("neighbor_distance", 1, (3.0,)),
    ("neighbor_yaw_rate", 1, (0.0,)),
)  # in the observation's units: 3 x neighbor_scale = 60 km behind
repeat = observation.encode


def absent(cfg, s, pairs, r_max):
    obs, idx = repeat(cfg, s, pairs, r_max)
    n, k = s["x"].shape[1], int(cfg.neighbors)
    layout = observation.observation_layout(cfg)
    for name, per, values in ABSENT:
        start = layout.slices[name].start
        for slot in range(n - 1, k):
            for j, v in enumerate(values):
                obs[..., start + slot * per + j] = v
    return obs, idx


def main() -> None:
    torch.set_num_threads(1)
    ec = to_object(compose("evaluate", []))
    _, payload = load_actors(RUN)
    saved = {k: v for k, v in payload["env"].items() if k in EnvConfig.__dataclass_fields__}
    for mode, encode in (("repeat", repeat), ("absent", absent)):
        observation.encode = encode
        for n in (2, 3):
            env_cfg = EnvConfig(**(saved | {"agents": n, "record": False})).validate()
            onboard = OnboardConfig(**(payload["onboard"] | {"switch_m": 0.0}))
            rep = evaluate(
                env_cfg,
                ec.wind,
                ec.reward,
                policy="learned",
                checkpoint=RUN,
                rounds=100,
                seed=2024,
                onboard_cfg=onboard,
                out_dir=Path(tempfile.mkdtemp()),
                figures=False,
                trajectories=False,
            )
            print(
                json.dumps(
                    {"fill": mode, "agents": n, **{k: rep[k] for k in ("mean_miss_km", "hit_rate", "collisions")}}
                )
            )
    observation.encode = repeat


if __name__ == "__main__":
    main()
