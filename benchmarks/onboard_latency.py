"""Latency of one cluster decision on one CPU thread: the actor network alone, each onboard layer, and the
whole onboard stack (the conflict map where the actors read one, the actor, then the planner switch, the
separation layer, then the geofence), for a checkpoint's actors in the default flight, on the observations and
datalink of real states of the paper's test (not random ones).

    python benchmarks/onboard_latency.py [--checkpoint RUN_DIR|actors.pt] [--states 50] [--repeats 20] [--agents N]
                                         [--onboard ARTEFACT.pt2]   # python export.py what=onboard

The states are those the flight visits (the first --states decisions of round 0..); each part is timed
over them (median of --repeats passes, each over all states, time.perf_counter). The reference is the
actor alone, in the same run. Last line, JSON: {"ms_per_cluster_decision": {"actor": .., "geofence": ..,
"switch_eager": .., "switch_compiled": .., ["separation": ..,] ["conflict_map_compiled": ..,] "stack_compiled": ..,
"stack_eager": .., ["onboard_step": ..]}, "ms_per_aircraft_decision": {the same / N, and "onboard_step_one_row":
one aircraft alone},
"stack_over_actor": .., ["onboard_bytes": ..]}. With --onboard, the exported onboard step (deploy.step) is timed on the
same states as the stacks, in the same process.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from dataclasses import replace
from pathlib import Path

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from glider_torchrl.cli import REFERENCE
from glider_torchrl.config import EnvConfig
from glider_torchrl.env import GliderClusterEnv
from glider_torchrl.env.decoded import Decode
from glider_torchrl.eval.evaluate import load_actors
from glider_torchrl.keys import DATALINK, LATCH, MAP, NEIGHBOR_INDEX, OBS
from glider_torchrl.onboard import Geofence, OnboardConfig, PlannerSwitch, flight_stack
from glider_torchrl.onboard.stack import conflict_map, same_gains, separation_layer


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--states", type=int, default=50)
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--checkpoint", default=str(REFERENCE))
    p.add_argument("--agents", type=int, default=None, help="the cluster size flown (default: the trained one)")
    p.add_argument("--onboard", default=None, help="an exported onboard step (python export.py what=onboard)")
    args = p.parse_args()
    torch.set_num_threads(1)
    actor, payload = load_actors(args.checkpoint, agents=args.agents)
    cfg, onboard = EnvConfig(**payload["env"]), OnboardConfig(**payload["onboard"]).validate()
    if args.agents is not None:
        cfg = replace(cfg, agents=args.agents)
    reads_map = int(payload["actor"].get("map_plans", 0)) > 0
    env = flight_stack(
        GliderClusterEnv(replace(cfg.scenario(), clusters=1), seed=2024, datalink=True),
        replace(onboard, compile=False, conflict_map=reads_map),
    )
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        states = env.rollout(args.states, actor, break_when_any_done=False)  # [1, T]: the visited states
    # what an aircraft has at each decision (the decoded view is rebuilt inside each timed part, once)
    tds = [
        states[:, t].select(OBS, DATALINK, NEIGHBOR_INDEX, LATCH, *([MAP] if reads_map else [])).clone()
        for t in range(states.shape[1])
    ]
    base = env.base_env
    fence = Geofence(base.layout, onboard.fence_m, onboard.fence_s)
    gains = onboard.map_gains  # the map's and the switch's planner: the actors' teacher
    eager = PlannerSwitch(base.layout, base.datalink, onboard.switch_m, onboard.switch_s, gains=gains)
    fused = PlannerSwitch(base.layout, base.datalink, onboard.switch_m, onboard.switch_s, compile=True, gains=gains)
    dec = Decode(base.layout, base.datalink)
    layer = separation_layer(base, onboard)
    sep = layer if layer is not None else (lambda td: td)

    def stack(compile: bool):
        """The whole stack (the map where the actors read one, the actor, the switch, the separation layer, the
        geofence); the switch takes the planner's choice from the map the actors read where its radius is the
        map's (onboard.stack.flight_stack). Eager: what the onboard step (deploy.step) computes, layer by layer.
        Returns it and its map."""
        cmap = conflict_map(base, replace(onboard, compile=compile, conflict_map=True))[0] if reads_map else None
        switch = PlannerSwitch(
            base.layout,
            base.datalink,
            onboard.switch_m,
            onboard.switch_s,
            compile=compile,
            read_map=reads_map and same_gains(onboard),
            gains=gains,
        )
        features = (lambda td: cmap(dec(td))) if reads_map else dec  # noqa: E731
        return (lambda td: fence(sep(switch(actor(features(td)))))), cmap

    stack_compiled, cmap = stack(compile=True)
    stack_eager, _ = stack(compile=False)
    parts = {
        "actor": lambda td: actor(td),
        "geofence": lambda td: fence(actor(dec(td))),
        "switch_eager": lambda td: eager(actor(dec(td))),
        "switch_compiled": lambda td: fused(actor(dec(td))),
        **({"separation": lambda td: sep(actor(dec(td)))} if layer is not None else {}),
        **({"conflict_map_compiled": lambda td: cmap(dec(td))} if reads_map else {}),
        "stack_compiled": stack_compiled,
        "stack_eager": stack_eager,
    }
    extra = {}
    if args.onboard:
        from glider_torchrl.deploy.step import load_step

        run, meta = load_step(args.onboard)
        flat = lambda td, k: td.get(k).flatten(0, 1).contiguous()  # noqa: E731
        one = (
            lambda td, i=0: run(
                *(flat(td, k)[i : i + 1] for k in (OBS, DATALINK)),  # noqa: E731
                flat(td, LATCH).squeeze(-1)[i : i + 1],
            )
        )
        if meta["rows"].startswith("exactly"):  # one aircraft per call: the cluster's aircraft one after another
            parts["onboard_step"] = lambda td: [one(td, i) for i in range(base.n_agents)]
        else:
            parts["onboard_step"] = lambda td: run(flat(td, OBS), flat(td, DATALINK), flat(td, LATCH).squeeze(-1))
        parts["onboard_step_one_row"] = one
        extra["onboard_rows"] = meta["rows"]
        extra["onboard_bytes"] = Path(args.onboard).stat().st_size
    ms = {}
    with torch.no_grad():
        for name, fn in parts.items():
            for td in tds[:3]:
                fn(td.clone())  # warm-up (and the compile)
            passes = []
            for _ in range(args.repeats):
                batch = [td.clone() for td in tds]
                t0 = time.perf_counter()
                for td in batch:
                    fn(td)
                passes.append((time.perf_counter() - t0) / len(batch) * 1e3)
            ms[name] = round(statistics.median(passes), 3)
    print(f"{'part':16s} {'ms per cluster decision':>24s}")
    for name, v in ms.items():
        print(f"{name:16s} {v:24.3f}")
    n = base.n_agents
    per_aircraft = {k: round(v if k.endswith("one_row") else v / n, 4) for k, v in ms.items()}
    ms.pop("onboard_step_one_row", None)
    print(
        json.dumps(
            {
                "ms_per_cluster_decision": ms,
                "ms_per_aircraft_decision": per_aircraft,
                "agents": n,
                "stack_over_actor": round(ms["stack_compiled"] / ms["actor"], 1),
                **extra,
                "states": len(tds),
                "threads": 1,
            }
        )
    )


if __name__ == "__main__":
    main()
