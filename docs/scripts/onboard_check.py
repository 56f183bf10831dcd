"""The exported onboard step against the eager flight stack on the paper's test (docs/results.md, "The onboard
step"): every decision of the eager stack's flight (100 rounds x 12 aircraft, gusty wind <= 30 m/s, seed 2024),
made again by the artefact on the same inputs (the action's difference, the switch's and the geofence's decisions),
then both flights' reports; one JSON line. The reports are those of

    python evaluate.py checkpoint=RUN onboard.compile=false      # the eager flight stack
    python evaluate.py onboard_step=ARTEFACT                             # the artefact flown in its place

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

from glider_torchrl.config import EnvConfig
from glider_torchrl.deploy.step import load_step, redecide
from glider_torchrl.env.reward import RewardConfig
from glider_torchrl.eval.evaluate import evaluate
from glider_torchrl.onboard import OnboardConfig
from glider_torchrl.rl.checkpoint import load_actors
from glider_torchrl.sim.config import WindConfig

KEYS = (
    "mean_miss_km",
    "hit_rate",
    "collisions",
    "out_of_area",
    "switch_share",
    "switch_decision_share",
    "geofence_override_share",
    "tail_share",
    "decision_latency_ms",
)


def decisions(checkpoint, run, rounds: int, seed: int) -> dict:
    ref, got = redecide(checkpoint, run, rounds, seed)
    d = (ref[0] - got[0]).abs().flatten()
    return {
        "decisions": d.numel(),
        "action_diff_max": float(d.max()),
        "action_diff_over_1e-5_share": float((d > 1e-5).float().mean()),
        "action_diff_p99": float(d.quantile(0.99)),
        "switch_same_share": float((ref[1] == got[1]).float().mean()),
        "fence_same_share": float((ref[2] == got[2]).float().mean()),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--onboard", required=True)
    p.add_argument("--checkpoint", default="models/default")
    p.add_argument("--rounds", type=int, default=100)
    p.add_argument("--seed", type=int, default=2024)
    args = p.parse_args()
    torch.set_num_threads(1)
    run, meta = load_step(args.onboard)
    out = {
        "onboard": args.onboard,
        "checkpoint": args.checkpoint,
        **decisions(args.checkpoint, run, args.rounds, args.seed),
    }
    _, payload = load_actors(args.checkpoint)
    env_cfg, onboard = EnvConfig(**payload["env"]), replace(OnboardConfig(**payload["onboard"]), compile=False)
    with tempfile.TemporaryDirectory() as tmp:
        for name, kw in (
            ("eager", {"checkpoint": args.checkpoint}),
            ("exported", {"checkpoint": args.checkpoint, "onboard_step": Path(args.onboard)}),
        ):
            r = evaluate(
                env_cfg,
                WindConfig(),
                RewardConfig(),
                policy="learned",
                rounds=args.rounds,
                seed=args.seed,
                out_dir=Path(tmp) / name,
                figures=False,
                trajectories=False,
                onboard_cfg=onboard,
                **kw,
            )
            out[name] = {k: r.get(k) for k in KEYS}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
