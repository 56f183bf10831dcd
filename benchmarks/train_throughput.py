"""Training throughput of the default config: environment frames/s (collection with the exploring
actors) and gradient steps/s (DDPGLoss + optimisers + SoftUpdate), and where one update's time goes;
the same for the whole-cluster critic (`algo.critic_scope=cluster`) as the reference, in the same run,
and the collection rate without the onboard geofence (`onboard.layers=false`).

    python benchmarks/train_throughput.py [--updates 50] [--overrides agents=12 algo.critic_hidden=256]

Prints a profile table of one update (torch.profiler, top ops by self CPU time) and, as the
last line, JSON: {"env_frames_per_s": ..., "grad_steps_per_s": ..., ...}.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from glider_torchrl.config import compose  # noqa: E402
from glider_torchrl.config import to_object as to_train_config
from glider_torchrl.rl.trainer import Trainer  # noqa: E402


def bench(overrides: list[str], iterations: int, updates: int, show_profile: bool) -> dict:
    cfg = to_train_config(compose("train", ["logger=none", "progress=false", "device=cpu", *overrides]))
    tr = Trainer(cfg, Path(tempfile.mkdtemp(prefix="train_bench_")))
    tr.start_maddpg()  # the MADDPG stage's parts (after the teacher stage where the recipe has one)
    m = tr.maddpg
    it = iter(m.collector)
    m.store(next(it))  # warm-up and first data
    t0 = time.perf_counter()
    frames = 0
    for _ in range(iterations):
        data = next(it)
        frames += data.numel()
        m.store(data)
    collect_s = time.perf_counter() - t0
    for _ in range(5):
        tr.update()  # warm-up
    t0 = time.perf_counter()
    for _ in range(updates):
        tr.update()
    update_s = time.perf_counter() - t0

    if show_profile:
        from torch.profiler import ProfilerActivity, profile, record_function

        with profile(activities=[ProfilerActivity.CPU]) as prof:
            for _ in range(5):
                with record_function("update"):
                    tr.update()
        print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=15))
    # phases of one update, timed separately
    phases = {}
    batch = m.buffer.sample()
    t = time.perf_counter()
    [m.buffer.sample() for _ in range(20)]
    phases["sample_ms"] = (time.perf_counter() - t) / 20 * 1e3
    t = time.perf_counter()
    for _ in range(20):
        losses = m.loss(batch)
    phases["loss_forward_ms"] = (time.perf_counter() - t) / 20 * 1e3
    t = time.perf_counter()
    for _ in range(20):
        losses = m.loss(batch)
        (losses["loss_actor"] + losses["loss_value"]).backward()
    phases["forward_backward_ms"] = (time.perf_counter() - t) / 20 * 1e3
    m.opt_actor.zero_grad(), m.opt_critic.zero_grad()
    t = time.perf_counter()
    [m.target_updater.step() for _ in range(20)]
    phases["soft_update_ms"] = (time.perf_counter() - t) / 20 * 1e3
    m.collector.shutdown()
    return {
        "env_frames_per_s": frames / collect_s,
        "agent_steps_per_s": frames * tr.env.base_env.n_agents / collect_s,
        "grad_steps_per_s": updates / update_s,
        "agents": tr.env.base_env.n_agents,
        "clusters": tr.clusters,
        "batch_size": cfg.algo.batch_size,
        "critic_scope": cfg.algo.critic_scope,
        "threads": torch.get_num_threads(),
        **{k: round(v, 3) for k, v in phases.items()},
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--iterations", type=int, default=3, help="collections timed (one episode per cluster each)")
    ap.add_argument("--updates", type=int, default=50, help="gradient steps timed")
    ap.add_argument("--overrides", nargs="*", default=[])
    args = ap.parse_args()
    out = bench(args.overrides, args.iterations, args.updates, show_profile=True)
    # reference in the same run: the whole-cluster critic (Eqs. 18-20 as printed)
    # (without the conflict map: the recipe's critic reads it only with critic_scope=neighbors)
    ref = bench(
        [*args.overrides, "algo.critic_scope=cluster", "algo.critic_map=false"],
        args.iterations,
        args.updates,
        show_profile=False,
    )
    # and collection without the recipe's onboard geofence (onboard.layers=false), for its cost
    bare = bench([*args.overrides, "onboard.layers=false"], args.iterations, 5, show_profile=False)
    print("phases of one update:", json.dumps({k: v for k, v in out.items() if k.endswith("_ms")}))
    print("reference (algo.critic_scope=cluster):", json.dumps(ref))
    out.update(
        reference_grad_steps_per_s=ref["grad_steps_per_s"],
        reference_critic_scope="cluster",
        grad_speedup_vs_reference=out["grad_steps_per_s"] / ref["grad_steps_per_s"],
        env_frames_per_s_without_geofence=bare["env_frames_per_s"],
    )
    print(json.dumps(out))


if __name__ == "__main__":
    main()
