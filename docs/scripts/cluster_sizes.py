"""The cluster-size table of docs/results.md ("One shared actor, any cluster size"): parameter-shared actors
trained at one cluster size, flown at others on the paper's test (100 rounds, gusty wind <= 30 m/s, seed
2024), in the default flight and alone behind the geofence, beside the classical planner on the same
scenarios; one JSON line each. It does in one process (one compile of the planner) what these do:

    python evaluate.py checkpoint=RUN agents=N                        # default flight
    python evaluate.py checkpoint=RUN agents=N onboard.switch_m=0  # the actors alone
    python evaluate.py policy=baseline agents=N                       # the classical planner

usage: python docs/scripts/cluster_sizes.py --sizes 3 6 12 24 48 --runs models/reference [--baseline] [--out F]
       python docs/scripts/cluster_sizes.py --table F [F ...]     # the markdown table of such JSON lines
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import torch

from glider_torchrl.config import EnvConfig, compose, to_object
from glider_torchrl.eval.evaluate import evaluate, load_actors
from glider_torchrl.onboard import OnboardConfig

KEYS = (
    "mean_miss_km",
    "hit_rate",
    "collisions",
    "out_of_area",
    "switch_share",
    "separation_share",
    "min_separation_km",
    "decision_latency_ms",
    "density_per_1000km2",
    "closest_approach_p1_km",
    "closest_approach_p5_km",
    "closest_approach_median_km",
)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[3, 6, 12, 24, 48])
    p.add_argument("--runs", nargs="*", default=[])
    p.add_argument("--flights", nargs="+", default=["default", "alone"], choices=["default", "alone"])
    p.add_argument("--baseline", action="store_true", help="also the classical planner (policy=baseline)")
    p.add_argument("--rounds", type=int, default=100)
    p.add_argument("--seed", type=int, default=2024)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument(
        "--dense-at",
        type=int,
        default=48,
        help="sizes above this fly a task space scaled to its density (env.area_scale = N / this)",
    )
    p.add_argument("--out", type=Path, help="also append the JSON lines to this file")
    p.add_argument("--table", type=Path, nargs="+", help="print the markdown table of these JSON-line files, and stop")
    args = p.parse_args()
    if args.table:
        print(table([json.loads(line) for f in args.table for line in f.read_text().splitlines() if line.strip()]))
        return
    torch.set_num_threads(args.threads)
    ec = to_object(compose("evaluate", []))
    tmp = Path(tempfile.mkdtemp())
    for n in args.sizes:
        scale = max(1.0, n / args.dense_at)
        jobs = [(run, flight) for run in args.runs for flight in args.flights]
        jobs += [("baseline", "baseline")] if args.baseline else []
        for run, flight in jobs:
            if run == "baseline":
                env_cfg = replace(
                    to_object(compose("evaluate", [f"agents={n}", f"env.area_scale={scale:g}"])).env, record=False
                )
                onboard, policy, ckpt = ec.onboard, "baseline", None
            else:
                _, payload = load_actors(run)
                saved = {k: v for k, v in payload["env"].items() if k in EnvConfig.__dataclass_fields__}
                env_cfg = EnvConfig(
                    **(saved | {"agents": n, "record": False, "area_scale": scale})
                )  # the k neighbours it was trained with
                onboard = replace(
                    OnboardConfig(**payload["onboard"]), **({"switch_m": 0.0} if flight == "alone" else {})
                )
                policy, ckpt = "learned", run
            # a fresh compile per cell: the earlier sizes' compiled code slowed the latency measured
            torch._dynamo.reset()
            t0 = time.perf_counter()
            rep = evaluate(
                env_cfg.validate(),
                ec.wind,
                ec.reward,
                policy=policy,
                checkpoint=ckpt,
                rounds=args.rounds,
                seed=args.seed,
                out_dir=tmp,
                figures=False,
                trajectories=False,
                baseline="planner",
                onboard_cfg=onboard,
            )
            row = {
                "agents": n,
                "area_scale": scale,
                "rounds": args.rounds,
                "run": run,
                "flight": flight,
                **{k: rep.get(k) for k in KEYS},
                "eval_s": round(time.perf_counter() - t0, 1),
            }
            line = json.dumps(row)
            print(line, flush=True)
            if args.out:
                with open(args.out, "a") as f:
                    f.write(line + "\n")


def table(rows: list[dict]) -> str:
    """One line per (policy, flight), one column group per cluster size: miss km / hit % / pairs / out / switch % /
    separation layer % (of the aircraft) / closest approach p1 km / decision latency per aircraft (ms: the cluster
    decision's median over N)."""
    sizes = sorted({r["agents"] for r in rows})

    def head(n):
        r = next(r for r in rows if r["agents"] == n)
        scale = r.get("area_scale", 1.0)
        dens = r.get("density_per_1000km2")
        rounds = r.get("rounds", 100)
        return (
            f"N'={n}"
            + (f" (area x{scale:g})" if scale != 1.0 else "")
            + (f", {dens:.1f}/1000 km^2" if dens else "")
            + (f", {rounds} rounds" if rounds != 100 else "")
        )

    lines = ["| policy | flight | " + " | ".join(head(n) for n in sizes) + " |", "|---|---|" + "---|" * len(sizes)]
    for key in dict.fromkeys((r["run"], r["flight"]) for r in rows):
        cells = []
        for n in sizes:
            r = next((r for r in rows if (r["run"], r["flight"]) == key and r["agents"] == n), None)
            if r is None:
                cells.append("")
                continue
            sw = "" if r["switch_share"] is None else f" / sw {100 * r['switch_share']:.1f}%"
            sw += "" if r.get("separation_share") is None else f" / sep {100 * r['separation_share']:.1f}%"
            p1 = "" if r.get("closest_approach_p1_km") is None else f" / p1 {r['closest_approach_p1_km']:.2f} km"
            ms = "" if r.get("decision_latency_ms") is None else f" / {r['decision_latency_ms'] / n:.1f} ms"
            cells.append(
                f"{r['mean_miss_km']:.3f} km / {100 * r['hit_rate']:.2f}% / {r['collisions']} pairs / "
                f"{r['out_of_area']} out{sw}{p1}{ms}"
            )
        lines.append(f"| {key[0]} | {key[1]} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
