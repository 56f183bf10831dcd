"""The learned actors' table of docs/results.md ("Actors taught by the planner"): each run's actors on the
paper's test (100 rounds x 12 aircraft, gusty wind <= 30 m/s) under several evaluation seeds, in the default
flight and alone behind the geofence (onboard.switch_m=0), beside the strongest classical planner on the
same scenarios; one JSON line each. It does in one process (one compile of the planner) what these do:

    python evaluate.py checkpoint=RUN seed=T                        # default flight
    python evaluate.py checkpoint=RUN seed=T onboard.switch_m=0  # the actors alone
    python evaluate.py policy=baseline seed=T                       # the classical planner

usage: python docs/scripts/teacher_tests.py --seeds 2024 7 11 --runs outputs/issue16/seed0 ... [--baseline] [--clones]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from glider_torchrl.checks import from_mapping
from glider_torchrl.config import EnvConfig, compose, to_object
from glider_torchrl.eval.evaluate import evaluate, load_actors
from glider_torchrl.onboard import OnboardConfig

KEYS = (
    "mean_miss_km",
    "hit_rate",
    "collisions",
    "out_of_area",
    "tail_share",
    "tail_add_km",
    "body_mean_km",
    "closest_approach_p5_km",
    "closest_approach_median_km",
    "switch_share",
    "switch_decision_share",
    "geofence_override_share",
    "decision_latency_ms",
)


def clone_of(run: str, out: Path) -> str:
    """The frozen clone under a two-stage run's residual, written as an actors.pt of its own (in `out`)."""
    import torch

    from glider_torchrl.rl.checkpoint import resolve_checkpoint, safe_load

    payload = safe_load(resolve_checkpoint(run))
    spec = {k: v for k, v in payload["actor"].items() if k != "residual"}
    sd = {k.replace("module.base.", "module."): v for k, v in payload["state_dict"].items() if ".residual." not in k}
    path = out / f"clone_{Path(run).name}.pt"
    torch.save({**payload, "actor": spec, "state_dict": sd}, path)
    return str(path)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[2024, 7, 11])
    p.add_argument("--runs", nargs="*", default=[])
    p.add_argument("--baseline", action="store_true", help="also the classical planner (policy=baseline)")
    p.add_argument(
        "--clones",
        action="store_true",
        help="also each two-stage run's frozen clone alone (the teacher stage's actors, its residual dropped)",
    )
    p.add_argument("--eager", action="store_true", help="the predictors uncompiled (onboard.compile=false)")
    args = p.parse_args()
    ec = to_object(compose("evaluate", ["onboard.compile=false"] if args.eager else []))
    out = Path(tempfile.mkdtemp())
    runs = list(args.runs) + ([clone_of(run, out) for run in args.runs] if args.clones else [])
    for seed in args.seeds:
        jobs = [(run, flight) for run in args.runs for flight in ("default", "alone")]
        jobs += [(run, "alone") for run in runs[len(args.runs) :]]  # the clones: alone
        jobs += [("baseline", "baseline")] if args.baseline else []
        for run, flight in jobs:
            if run == "baseline":
                env_cfg, onboard, policy, ckpt = ec.env, ec.onboard, "baseline", None
            else:
                _, payload = load_actors(run)
                env_cfg = from_mapping(EnvConfig, payload["env"], ignore_unknown=True)
                env_cfg = replace(env_cfg, record=False)
                onboard = replace(
                    from_mapping(OnboardConfig, payload["onboard"]),
                    **({"switch_m": 0.0} if flight == "alone" else {}),
                    **({"compile": False} if args.eager else {}),
                )
                policy, ckpt = "learned", run
            t0 = time.perf_counter()
            rep = evaluate(
                env_cfg,
                ec.wind,
                ec.reward,
                policy=policy,
                checkpoint=ckpt,
                rounds=ec.rounds,
                seed=seed,
                out_dir=out,
                figures=False,
                trajectories=False,
                baseline="planner",
                onboard_cfg=onboard,
            )
            row = {
                "run": run,
                "flight": flight,
                "seed": seed,
                **{k: rep.get(k) for k in KEYS},
                "eval_s": round(time.perf_counter() - t0, 1),
            }
            print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
