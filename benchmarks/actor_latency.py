"""Decision latency of the deterministic actor on one CPU thread: eager PyTorch (the TorchRL actor that
evaluate.py flies) against each export of it (export.py: ONNX on onnxruntime, the AOTInductor package), per
aircraft decision (one aircraft's inputs in, its action out, as an onboard computer runs it) and per cluster
decision (the N aircraft of a cluster at once), on inputs recorded in flight; with each export's largest
action difference from eager on those inputs.

    python benchmarks/actor_latency.py [--checkpoint RUN_DIR|actors.pt] [--repeats 2000] [--formats onnx pt2]

Each figure is the median over --repeats calls (time.perf_counter), cycling through the recorded inputs. The
reference is eager PyTorch, timed in the same run. A format whose dependencies are missing (onnx, onnxruntime:
pip install -e ".[export]") is left out of the JSON. Last line, JSON: {"per_aircraft_ms": {"eager": ..,
"onnx": .., "pt2": ..}, "per_cluster_ms": {...}, "max_abs_action_diff": {"onnx": .., "pt2": ..}, ...}
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import torch

from glider_torchrl.cli import DAGGER
from glider_torchrl.deploy.export import export_actor, load_exported, recorded_inputs
from glider_torchrl.rl.checkpoint import load_actors


def median_ms(fn, inputs: list, repeats: int) -> float:
    for x in inputs[:20]:
        fn(*x)
    times = []
    for i in range(repeats):
        x = inputs[i % len(inputs)]
        t0 = time.perf_counter()
        fn(*x)
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1000.0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", default=str(DAGGER))
    p.add_argument("--repeats", type=int, default=2000)
    p.add_argument("--clusters", type=int, default=2, help="rounds flown to record the inputs")
    p.add_argument("--formats", nargs="+", default=["onnx", "pt2"], choices=["onnx", "pt2"])
    args = p.parse_args()
    torch.set_num_threads(1)
    rec = recorded_inputs(args.checkpoint, clusters=args.clusters)  # [M, N, width] each
    M, N = rec[0].shape[:2]
    actor, payload = load_actors(args.checkpoint)
    shared = bool(payload["actor"]["share_params"])
    one, _ = load_actors(args.checkpoint, agents=1) if shared else (None, None)
    clusters = [tuple(x[m] for x in rec) for m in range(M)]  # [N, width]: a cluster decision
    aircraft = [tuple(x[m, i : i + 1] for x in rec) for m in range(M) for i in range(N)]  # [1, width]

    with torch.no_grad():

        def eager_cluster(*x):
            return actor.module(*[t.unsqueeze(0) for t in x])[0]

        def eager_aircraft(*x):
            return one.module(*[t.unsqueeze(0) for t in x])[0]

        per_aircraft, per_cluster, diff = {}, {}, {}
        per_cluster["eager"] = median_ms(eager_cluster, clusters, args.repeats)
        if shared:
            per_aircraft["eager"] = median_ms(eager_aircraft, aircraft, args.repeats)
        truth = torch.cat([eager_cluster(*x) for x in clusters])
        out_dir = Path(tempfile.mkdtemp())
        for fmt in args.formats:
            try:
                t0 = time.perf_counter()
                path = export_actor(args.checkpoint, fmt, out_dir / f"actor.{fmt}")
                export_s = time.perf_counter() - t0
                run = load_exported(path)
            except ImportError as e:
                print(f'{fmt}: left out ({e.name} is missing; pip install -e ".[export]")', flush=True)
                continue
            per_cluster[fmt] = median_ms(run, clusters, args.repeats)
            if shared:
                per_aircraft[fmt] = median_ms(run, aircraft, args.repeats)
            diff[fmt] = float((torch.cat([run(*x) for x in clusters]) - truth).abs().max())
            print(
                f"{fmt}: exported in {export_s:.1f} s, {path.stat().st_size / 1e3:.0f} kB; per cluster "
                f"{per_cluster[fmt]:.4f} ms (eager {per_cluster['eager']:.4f}), max |action diff| {diff[fmt]:.2e}",
                flush=True,
            )
    print(
        json.dumps(
            {
                "per_aircraft_ms": per_aircraft,
                "per_cluster_ms": per_cluster,
                "max_abs_action_diff": diff,
                "checkpoint": str(args.checkpoint),
                "agents": int(N),
                "recorded_decisions": int(M),
                "threads": torch.get_num_threads(),
            }
        )
    )


if __name__ == "__main__":
    main()
