"""Where a two-stage run's residual moves the miss: its actors and its frozen clone, alone behind the geofence, on
the same rounds; per aircraft, which ones the residual takes past 1 km, and how hard the residual pushes there.

usage: python docs/scripts/residual_tail.py RUN [--seed 10000] [--rounds 20]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import tempfile
from dataclasses import replace
from pathlib import Path

import torch

from glider_torchrl.checks import from_mapping
from glider_torchrl.config import EnvConfig
from glider_torchrl.env.cluster import GliderClusterEnv
from glider_torchrl.env.metrics import fly_rounds
from glider_torchrl.env.reward import RewardConfig
from glider_torchrl.eval.evaluate import fly, load_actors
from glider_torchrl.keys import ACTION
from glider_torchrl.onboard.stack import OnboardConfig, flight_stack
from glider_torchrl.sim.config import WindConfig

_spec = importlib.util.spec_from_file_location("tt", Path(__file__).with_name("teacher_tests.py"))
_tt = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_tt)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("run")
    p.add_argument("--seed", type=int, default=10000)
    p.add_argument("--rounds", type=int, default=20)
    a = p.parse_args()
    clone_path = _tt.clone_of(a.run, Path(tempfile.mkdtemp()))
    misses, residual = {}, None
    for name, ckpt in (("final", a.run), ("clone", clone_path)):
        actor, payload = load_actors(ckpt)
        env_cfg = from_mapping(EnvConfig, payload["env"], ignore_unknown=True)
        scn = replace(env_cfg.scenario(), clusters=a.rounds, record=True)
        onboard = replace(from_mapping(OnboardConfig, payload["onboard"]), switch_m=0.0, conflict_map=True)
        env = flight_stack(GliderClusterEnv(scn, WindConfig(), RewardConfig(), seed=a.seed, datalink=True), onboard)
        _, traj = fly(env, actor, a.seed)
        misses[name] = traj["miss_km"]
        if name == "final":  # the residual each aircraft flew: the final action minus the clone's on the same states
            td = fly_rounds(env, actor, a.seed)
            clone_actor, _ = load_actors(clone_path)
            with torch.no_grad():
                residual = (td.get(ACTION) - clone_actor(td.clone()).get(ACTION)).squeeze(-1)  # [R, T, N]
    f, c = misses["final"], misses["clone"]
    new_tail = (f > 1.0) & (c <= 1.0)
    r_abs = residual.abs().mean(1)  # [R, N]
    out = {
        "aircraft": int(f.numel()),
        "final_tail": int((f > 1).sum()),
        "clone_tail": int((c > 1).sum()),
        "taken_past_1km": int(new_tail.sum()),
        "brought_inside_1km": int(((c > 1) & (f <= 1)).sum()),
        "their_clone_miss_km": [round(float(x), 3) for x in c[new_tail]],
        "their_final_miss_km": [round(float(x), 3) for x in f[new_tail]],
        "mean_abs_residual_there": round(float(r_abs[new_tail].mean()), 4) if bool(new_tail.any()) else None,
        "mean_abs_residual_elsewhere": round(float(r_abs[~new_tail].mean()), 4),
        "residual_at_its_bound_share": round(float((residual.abs() > 0.14).float().mean()), 4),
        "body_final_km": round(float(f[f <= 1].mean()), 4),
        "body_clone_km": round(float(c[c <= 1].mean()), 4),
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
