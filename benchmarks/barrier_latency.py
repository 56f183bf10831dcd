"""The barrier filter's cost per aircraft decision in an exported onboard step, at a cluster size.

    python benchmarks/barrier_latency.py [--agents 96] [--area-scale 2] [--states 10] [--repeats 20]

Two AOTInductor packages are built from the same code the onboard step runs (deploy.step: env.decoded.decode, then
onboard.Barrier.decide): the decode alone (the reference) and the decode with the filter. Both are timed on one CPU
thread, one call per cluster decision (every aircraft a row, each on its own observation and datalink), on the
states of a flight by the range-excess law through the paper's scenarios (seed 2024). The filter's cost is the
difference. Last line, JSON: {"agents", "ms_per_cluster_decision": {"decode", "decode_and_barrier",
"barrier_eager"}, "barrier_ms_per_aircraft_decision", "states", "threads"}.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import torch
from torch import nn

from glider_torchrl.env import GliderClusterEnv
from glider_torchrl.env.decoded import decode
from glider_torchrl.guidance.policy import baseline_policy
from glider_torchrl.keys import ACTION, DATALINK, LINK, OBS, OWN
from glider_torchrl.onboard import OnboardConfig
from glider_torchrl.onboard.stack import separation_layer


class Step(nn.Module):
    """decode, then (with the filter) Barrier.decide on a zero nominal action: rows are aircraft."""

    def __init__(self, env: GliderClusterEnv, barrier):
        super().__init__()
        self.layout, self.datalink, self.barrier = env.layout, env.datalink, barrier

    def forward(self, observation, datalink):
        v = decode(self.layout, self.datalink, observation, datalink)
        a = torch.zeros_like(v[OWN]["r"])
        if self.barrier is None:
            return a + v[OWN]["r"] + v[LINK]["rel"].sum((-1, -2))  # the decode's outputs, used
        return self.barrier.decide(v[OWN], v[LINK], a)[0]


def package(module: nn.Module, args, where: Path):
    from torch._inductor import aoti_compile_and_package, aoti_load_package

    with torch.no_grad():
        program = torch.export.export(module, args)
    path = aoti_compile_and_package(program, package_path=str(where))
    loader = aoti_load_package(path).loader
    return lambda *xs: loader.run(list(xs))


def timed(fn, states, repeats: int) -> float:
    for o, d in states[:2]:
        fn(o, d)
    passes = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for o, d in states:
            fn(o, d)
        passes.append((time.perf_counter() - t0) / len(states) * 1e3)
    return round(statistics.median(passes), 3)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--agents", type=int, default=96)
    p.add_argument("--area-scale", type=float, default=2.0)
    p.add_argument("--states", type=int, default=10)
    p.add_argument("--repeats", type=int, default=20)
    args = p.parse_args()
    torch.set_num_threads(1)
    env = GliderClusterEnv(
        {"agents": args.agents, "clusters": 1, "area_scale": args.area_scale}, seed=2024, datalink=True
    )
    law = baseline_policy(env, "law")
    env.set_seed(2024)
    td = env.reset()
    states = []
    with torch.no_grad():
        for _ in range(args.states):  # the launch box and the first decisions: where every aircraft has many in range
            states.append((td.get(OBS)[0].contiguous(), td.get(DATALINK)[0].contiguous()))
            td.set(ACTION, law.act(td.get(OBS)).unsqueeze(-1))
            _, td = env.step_and_maybe_reset(td)
    barrier = separation_layer(env, OnboardConfig())
    with tempfile.TemporaryDirectory() as tmp:
        ref = package(Step(env, None).eval(), states[0], Path(tmp) / "decode.pt2")
        full = package(Step(env, barrier).eval(), states[0], Path(tmp) / "barrier.pt2")
        eager = Step(env, barrier).eval()
        with torch.no_grad():
            ms = {
                "decode": timed(ref, states, args.repeats),
                "decode_and_barrier": timed(full, states, args.repeats),
                "barrier_eager": timed(eager, states, args.repeats),
            }
    cost = (ms["decode_and_barrier"] - ms["decode"]) / args.agents
    print(
        json.dumps(
            {
                "agents": args.agents,
                "area_scale": args.area_scale,
                "ms_per_cluster_decision": ms,
                "barrier_ms_per_aircraft_decision": round(cost, 4),
                "states": len(states),
                "threads": 1,
            }
        )
    )


if __name__ == "__main__":
    main()
