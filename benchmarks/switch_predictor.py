"""Cost of the onboard shield's planner switch per decision: eager against `env.shield_compile=true`.

    python benchmarks/switch_predictor.py [--clusters 16] [--episodes 2] [--threads 0]

The default env (conf/env/paper.yaml: 12 aircraft, gusty wind up to 30 m/s, geofence, planner switch
on every other aircraft with shared intent), B = --clusters clusters (16: one training collection).
Two streams of actions, each flown for --episodes episodes of 50 decisions from the same scenarios:
- `law`: the classical law's own actions (avoidance off), traffic like that of trained actors, where
  a few percent of the aircraft are in predicted conflict;
- `random`: uniform actions in [-1, 1], a worst case: many aircraft in conflict, so the switch's
  second stage (the whole predictor) runs for many of them.
Each stream is flown on the eager shield's actions; at every decision the shield's law in eager mode
and compiled (`RangeExcessGuidance.compile`; its compiles fall in an untimed warm-up episode of each
stream) act on the same observation and action, and `shield(obs, action)` is timed for each with
time.perf_counter. The actions on which they differ (by more than 1e-5: float rounding that flips a
near-tie between two plans) are counted. Last line, one JSON object:
    {"clusters": 16, "law": {"eager_ms": .., "compiled_ms": .., "speedup": .., "differing_actions": ..,
     "actions": ..}, "random": {..}}
with ms the mean time of one shield call for all B x 12 aircraft.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf

from glider_torchrl.baseline import RangeExcessGuidance
from glider_torchrl.env import GliderClusterEnv, shield_switch_gains

CONF = Path(__file__).resolve().parents[1] / "conf"


def default_env(clusters: int, seed: int) -> GliderClusterEnv:
    env_cfg = OmegaConf.to_container(OmegaConf.load(CONF / "env" / "paper.yaml"))
    wind_cfg = OmegaConf.to_container(OmegaConf.load(CONF / "wind" / "gusty.yaml"))
    for d in (env_cfg, wind_cfg):
        d.pop("defaults", None)
    env_cfg.update(agents=12, clusters=clusters, shield_compile=False)
    return GliderClusterEnv(env_cfg, wind_cfg, {}, seed=seed)


def fly(clusters, eager, fused, actions_of, episodes: int, seed: int, timed: bool = True) -> dict:
    """Fly `episodes` episodes of a fresh env (the same scenarios for the same seed) on the eager shield's
    actions; at every decision both shields act on the same observation and action, each timed."""
    env = default_env(clusters, seed)
    t_e, t_c, n, differ = 0.0, 0.0, 0, 0
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for _ in range(episodes):
            td = env.reset()
            for _ in range(env.max_steps):
                obs = env._shield_obs if env._shield_k else td["agents", "observation"]
                a = actions_of(td["agents", "observation"], gen)
                t0 = time.perf_counter()
                out_e = eager.shield(obs, a)
                t1 = time.perf_counter()
                out_c = fused.shield(obs, a)
                t2 = time.perf_counter()
                t_e, t_c, n = t_e + t1 - t0, t_c + t2 - t1, n + 1
                differ += int(((out_e - out_c).abs() > 1e-5).sum())
                td["agents", "action"] = out_e.unsqueeze(-1)
                _, td = env.step_and_maybe_reset(td)
    return {"eager_ms": round(1e3 * t_e / n, 2), "compiled_ms": round(1e3 * t_c / n, 2),
            "speedup": round(t_e / t_c, 2), "differing_actions": differ, "actions": n * clusters * env.n_agents}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--clusters", type=int, default=16)
    p.add_argument("--episodes", type=int, default=2)
    p.add_argument("--threads", type=int, default=0)
    args = p.parse_args()
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    env = default_env(args.clusters, seed=0)
    gains = shield_switch_gains(env.cfg)
    law_kw = dict(fence_m=env.cfg.shield_fence_m, fence_s=env.cfg.shield_fence_s, escape_m=0.0, sep_m=0.0, **gains)
    eager = RangeExcessGuidance(env.cfg, env.shield_layout, **law_kw)
    fused = RangeExcessGuidance(env.cfg, env.shield_layout, **law_kw).compile()
    plain = RangeExcessGuidance(env.cfg, env.layout, avoid_m=0.0, escape_m=0.0, sep_m=0.0)
    streams = {
        "law": lambda obs, gen: plain(obs).squeeze(-1),
        "random": lambda obs, gen: torch.rand(obs.shape[:-1], generator=gen) * 2 - 1,
    }
    for actions_of in streams.values():  # warm-up: the compiles of both stages, at the shapes these streams meet
        fly(args.clusters, eager, fused, actions_of, 1, seed=99)
    result = {"clusters": args.clusters}
    print(f"{'actions':8s} {'eager ms':>9s} {'compiled ms':>12s} {'speedup':>8s} {'differing actions':>18s}")
    for name, actions_of in streams.items():
        r = result[name] = fly(args.clusters, eager, fused, actions_of, args.episodes, seed=1)
        print(f"{name:8s} {r['eager_ms']:9.2f} {r['compiled_ms']:12.2f} {r['speedup']:8.2f} "
              f"{r['differing_actions']:>8d} of {r['actions']}")
    if not fused.compiled:
        raise SystemExit("the compiled predictor fell back to eager mode")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
