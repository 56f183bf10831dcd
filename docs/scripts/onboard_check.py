"""The exported onboard step against the eager flight stack on the paper's test (docs/results.md, "The onboard
step"): every decision of the eager stack's flight (100 rounds x 12 aircraft, gusty wind <= 30 m/s, seed 2024),
made again by the artefact on the same inputs (the action's difference, the switch's and the geofence's decisions),
then both flights' reports; one JSON line. The reports are those of

    python evaluate.py checkpoint=RUN env.shield_compile=false      # the eager flight stack
    python evaluate.py onboard=ARTEFACT                             # the artefact flown in its place

usage: python docs/scripts/onboard_check.py --onboard models/default/onboard.pt2 [--checkpoint models/default]
       [--rounds 100] [--seed 2024]
"""
from __future__ import annotations

import argparse
import json
import tempfile
from dataclasses import replace
from pathlib import Path

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from glider_torchrl.config import EnvConfig
from glider_torchrl.env import GliderClusterEnv
from glider_torchrl.eval.evaluate import evaluate
from glider_torchrl.keys import ACTION, DATALINK, FENCE, LATCH, OBS, SWITCH_ACTIVE
from glider_torchrl.rl.checkpoint import load_actors
from glider_torchrl.rl.onboard import load_step
from glider_torchrl.safety.stack import flight_stack
from glider_torchrl.env.reward import RewardConfig
from glider_torchrl.sim.config import WindConfig

KEYS = ("mean_miss_km", "hit_rate", "collisions", "out_of_area", "switch_share", "switch_decision_share",
        "geofence_override_share", "tail_share", "decision_latency_ms")


@torch.no_grad()
def decisions(checkpoint, run, rounds: int, seed: int) -> dict:
    actor, payload = load_actors(checkpoint)
    cfg = EnvConfig(**payload["env"])
    onboard = replace(cfg.onboard(), shield_compile=False, conflict_map=True)
    env = flight_stack(GliderClusterEnv(replace(cfg.scenario(), clusters=rounds), seed=seed, datalink=True), onboard)
    env.set_seed(seed)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.rollout(env.base_env.max_steps, actor, break_when_any_done=False)
        diffs, switch_same, fence_same, n = [], 0, 0, 0
        for t in range(td.shape[1]):
            x = td[:, t]
            now = env.transform.inv(actor(x.clone()))
            rows = lambda k: x.get(k).flatten(0, 1).contiguous()  # noqa: E731
            a, fly, fenced, _ = run(rows(OBS), rows(DATALINK), rows(LATCH).squeeze(-1))
            diffs.append((now.get(ACTION).flatten() - a.flatten()).abs())
            switch_same += int((now.get(SWITCH_ACTIVE).flatten() == fly.flatten()).sum())
            fence_same += int((now.get(FENCE).flatten() == fenced.flatten()).sum())
            n += a.numel()
    d = torch.cat(diffs)
    return {"decisions": n, "action_diff_max": float(d.max()), "action_diff_over_1e-5_share": float((d > 1e-5).float().mean()),
            "action_diff_p99": float(d.quantile(0.99)), "switch_same_share": switch_same / n, "fence_same_share": fence_same / n}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--onboard", required=True)
    p.add_argument("--checkpoint", default="models/default")
    p.add_argument("--rounds", type=int, default=100)
    p.add_argument("--seed", type=int, default=2024)
    args = p.parse_args()
    torch.set_num_threads(1)
    run, meta = load_step(args.onboard)
    out = {"onboard": args.onboard, "checkpoint": args.checkpoint, **decisions(args.checkpoint, run, args.rounds, args.seed)}
    _, payload = load_actors(args.checkpoint)
    env_cfg = replace(EnvConfig(**payload["env"]), shield_compile=False)
    with tempfile.TemporaryDirectory() as tmp:
        for name, kw in (("eager", {"checkpoint": args.checkpoint}), ("exported", {"checkpoint": args.checkpoint,
                                                                                  "onboard_step": Path(args.onboard)})):
            r = evaluate(env_cfg, WindConfig(), RewardConfig(), policy="learned", rounds=args.rounds, seed=args.seed,
                         out_dir=Path(tmp) / name, figures=False, trajectories=False, **kw)
            out[name] = {k: r.get(k) for k in KEYS}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
