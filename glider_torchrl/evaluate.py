"""Decentralised evaluation on the paper's test (Sec. 5): trained actors and/or the classical baseline.

Only the actors are rebuilt, from `actors.pt`; each aircraft's action comes from its own actor and
its own observation. Every policy flies the same scenarios (same seed, one cluster per round).
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.envs.utils import ExplorationType, set_exploration_type

from .checkpoint import ACTORS_FORMAT, CheckpointError, safe_load
from .config import EnvConfig, RewardConfig, WindConfig
from .env import DATALINK_ONLY, GliderClusterEnv, layout_signature
from .metrics import summarize, terminal_info
from .models import OBS, make_actor

PAPER = {"mean_miss_km": 2.1, "min_miss_km": 0.06, "max_miss_km": 6.3, "hit_rate": 0.966}
REPORT_ROWS = [("mean miss (km)", "mean_miss_km"), ("median miss (km)", "median_miss_km"),
               ("p95 miss (km)", "p95_miss_km"), ("min miss (km)", "min_miss_km"), ("max miss (km)", "max_miss_km"),
               ("hit rate (<= 5 km)", "hit_rate"), ("hit rate (<= 1 km)", "hit_rate_1km"),
               ("collisions (pairs)", "collisions"), ("min separation (km)", "min_separation_km"),
               ("out of area (aircraft)", "out_of_area"), ("decision latency (ms)", "decision_latency_ms"),
               ("aircraft the planner switch flew", "switched_aircraft"),
               ("  their mean miss (km)", "switched_mean_miss_km"), ("  the others' mean miss (km)", "unswitched_mean_miss_km")]


def resolve_checkpoint(path) -> Path:
    p = Path(path)
    return p / "actors.pt" if p.is_dir() else p


def load_actors(path, device="cpu") -> tuple[TensorDictModule, dict]:
    """Rebuild the actors alone from actors.pt (no critic file is read)."""
    file = resolve_checkpoint(path)
    payload = safe_load(file, map_location=device)
    if not isinstance(payload, dict) or payload.get("format") != ACTORS_FORMAT:
        raise CheckpointError(f"{file} is not an actors.pt of this project (expected format {ACTORS_FORMAT!r})")
    try:
        actor = make_actor(payload["actor"], device)
        actor.load_state_dict(payload["state_dict"])
    except (KeyError, RuntimeError) as e:
        raise CheckpointError(f"corrupt actors in {file}: {e}") from e
    return actor.eval(), payload


def check_compatible(payload: dict, env: GliderClusterEnv, source: str) -> None:
    n = payload["actor"]["n_agents"]
    if n != env.n_agents:
        raise CheckpointError(f"{source} was trained for agents={n}, but the evaluation has agents={env.n_agents}; "
                              f"pass agents={n} or another checkpoint")
    # actors read the observation before the datalink-only features (env.neighbor_intent), so actors
    # trained without them fly an env that has them
    policy_layout = [entry for entry in env.layout if entry[0] not in DATALINK_ONLY]
    if payload.get("layout_signature") not in (layout_signature(env.layout), layout_signature(policy_layout)):
        raise CheckpointError(
            f"{source} was trained on another observation layout ({payload.get('layout')}) than this env's "
            f"({[list(x) for x in env.layout]}); match env.neighbors/env.wind_cue to the training config")


def make_baseline(env: GliderClusterEnv) -> TensorDictModule:
    from .baseline import make_baseline_policy

    return make_baseline_policy(env)


@torch.no_grad()
def decision_latency_ms(policy, n_agents: int, obs_dim: int, repeats: int = 200) -> float:
    """Median wall time (ms, CPU) of one decision for a whole cluster: N observations in, N actions out."""
    td = TensorDict({OBS: torch.randn(1, n_agents, obs_dim)}, batch_size=[1])
    for _ in range(10):
        policy(td.clone())
    times = []
    for _ in range(repeats):
        x = td.clone()
        t0 = time.perf_counter()
        policy(x)
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1000.0)


def with_shield(policy, shield):
    """`policy` followed by the onboard safety layers `shield` (a RangeExcessGuidance) on its actions,
    each aircraft on its own observation: what env.shield does inside the env, as one policy. Where the
    shield reads a wider datalink than the policy's observation (env.shield_neighbors), it gets a random
    one of its own width: for timing only."""
    def shielded(td):
        td = policy(td)
        obs = td.get(OBS)
        if obs.shape[-1] != shield.obs_dim:
            obs = torch.randn(*obs.shape[:-1], shield.obs_dim, dtype=obs.dtype)
        td.set(("agents", "action"), shield.shield(obs, td.get(("agents", "action")).squeeze(-1)).unsqueeze(-1))
        return td
    return shielded


@torch.no_grad()
def fly(env: GliderClusterEnv, policy, seed: int) -> tuple[dict, dict]:
    """One round per cluster from the scenarios drawn under `seed`; returns the metrics and trajectories."""
    env.set_seed(seed)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.rollout(env.max_steps, policy, break_when_any_done=False)
    terminal = terminal_info(td)
    traj = env.trajectory()
    traj["miss_km"] = terminal["miss_km"].cpu()
    metrics = summarize(**terminal, hit_km=env.reward_cfg.hit_km)
    if env.cfg.shield and env.cfg.shield_switch_m > 0:  # aircraft the planner switch flew at one decision or more
        switched = env.switched.cpu()
        traj["switched"] = switched
        miss = terminal["miss_km"].cpu()
        metrics["switched_aircraft"] = int(switched.sum())
        metrics["switched_mean_miss_km"] = float(miss[switched].mean()) if bool(switched.any()) else None
        metrics["unswitched_mean_miss_km"] = float(miss[~switched].mean()) if not bool(switched.all()) else None
    return metrics, traj


def markdown_table(reports: dict[str, dict]) -> str:
    names = list(reports)
    lines = ["| metric | paper | " + " | ".join(names) + " |", "|---|---|" + "---|" * len(names)]
    for label, key in REPORT_ROWS:
        if all(key not in reports[n] for n in names):  # the switch's rows only where it flew
            continue
        paper = PAPER.get(key)
        cells = []
        for n in names:
            v = reports[n].get(key)
            cells.append("" if v is None else (f"{v:.3f}" if isinstance(v, float) else str(v)))
        lines.append(f"| {label} | {'' if paper is None else paper} | " + " | ".join(cells) + " |")
    for n in names:
        r = reports[n]
        lines.append(f"\n{n}: mean miss 95% CI [{r['mean_miss_km_ci95'][0]:.3f}, {r['mean_miss_km_ci95'][1]:.3f}] km, "
                     f"hit rate 95% CI [{r['hit_rate_ci95'][0]:.4f}, {r['hit_rate_ci95'][1]:.4f}]")
    return "\n".join(lines) + "\n"


def save_trajectories(path: Path, trajs: dict[str, dict], env: GliderClusterEnv) -> None:
    """trajectories.npz: for each policy P, arrays P/position [R, T+1, N, 3] (m), P/heading (rad),
    P/yaw_rate (rad/s), P/action (normalised, [-1, 1]; entry t led to state t), P/wind [R, T+1, N, 2]
    (m/s at each aircraft), P/miss_km [R, N], P/switched [R, N] (the planner switch flew it at one decision or
    more; with env.shield_switch_m > 0); plus target [R, N, 2] (m), dt (s) and the scenario."""
    out = {}
    for name, tr in trajs.items():
        for k in ("position", "heading", "yaw_rate", "action", "wind"):
            out[f"{name}/{k}"] = tr[k].transpose(0, 1).numpy()  # [R, T+1, N, ...]
        out[f"{name}/miss_km"] = tr["miss_km"].numpy()
        if "switched" in tr:
            out[f"{name}/switched"] = tr["switched"].numpy()
    first = next(iter(trajs.values()))
    out["target"] = first["target"].numpy()
    out["dt"] = np.float64(env.cfg.dt)
    out["time_s"] = np.arange(env.max_steps + 1) * env.cfg.dt
    c = env.cfg
    for k in ("v_xy", "v_z", "z0", "u_max", "space_x", "space_y", "space_z", "collision_radius"):
        out[f"scenario/{k}"] = np.float64(getattr(c, k))
    out["scenario/yaw_rate_max"] = np.float64(c.yaw_rate_max)
    out["scenario/t_f"] = np.float64(c.t_f)
    out["scenario/wind_max"] = np.float64(env.wind_cfg.max)
    out["scenario/wind_mode"] = np.array(env.wind_cfg.mode)
    np.savez_compressed(path, **out)


def evaluate(env_cfg: EnvConfig, wind_cfg: WindConfig, reward_cfg: RewardConfig, *, policy: str, checkpoint,
             rounds: int, seed: int, out_dir: Path, report_path: Path | None = None, figures: bool = True,
             trajectories: bool = True, device="cpu") -> dict:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    env_d = asdict(env_cfg) | {"clusters": int(rounds), "record": True}
    env = GliderClusterEnv(env_d, asdict(wind_cfg), asdict(reward_cfg), device=device, seed=seed)
    # env.shield is a learned policy's onboard layer; the classical law flies its own layers, without it
    law_env = env if not env.cfg.shield or policy == "learned" else GliderClusterEnv(
        env_d | {"shield": False}, asdict(wind_cfg), asdict(reward_cfg), device=device, seed=seed)
    policies = {}
    if policy in ("learned", "both"):
        actor, payload = load_actors(checkpoint, device)
        check_compatible(payload, env, str(resolve_checkpoint(checkpoint)))
        policies["learned"] = (actor, {"checkpoint": str(resolve_checkpoint(checkpoint)),
                                       "algo": payload.get("algo"), "trained_episodes": payload.get("episodes")})
    if policy in ("baseline", "both"):
        policies["baseline"] = (make_baseline(law_env), {"law": "range-excess guidance with wind-corrected aim"})
    scenario = {"env": asdict(env_cfg), "wind": asdict(wind_cfg), "reward": asdict(reward_cfg), "seed": seed,
                "t_f_s": env_cfg.t_f, "decisions": env.max_steps, "yaw_rate_max_rad_s": env_cfg.yaw_rate_max}
    reports, trajs = {}, {}
    for name, (pol, info) in policies.items():
        flown = law_env if name == "baseline" else env
        metrics, traj = fly(flown, pol, seed)
        timed = pol.to("cpu") if device == "cpu" else pol
        if flown.cfg.shield:  # the onboard safety layers act on every decision: time them with the policy
            timed = with_shield(timed, env._shield)
        metrics["decision_latency_ms"] = decision_latency_ms(timed, env.n_agents, env.obs_dim)
        reports[name] = {**metrics, "policy": name, **info, "onboard_shield": bool(flown.cfg.shield), "scenario": scenario}
        trajs[name] = traj
    result = reports[next(iter(reports))] if len(reports) == 1 else {"policies": reports, **{
        k: v for k, v in reports[next(iter(reports))].items() if k in ("rounds", "agents")}}
    report_path = Path(report_path) if report_path else out_dir / "report.json"
    report_path.parent.mkdir(parents=True, exist_ok=True)
    report_path.write_text(json.dumps(result, indent=2))
    md = markdown_table(reports)
    (out_dir / "report.md").write_text(
        f"# Evaluation: {rounds} rounds x {env.n_agents} aircraft, wind {wind_cfg.mode} up to {wind_cfg.max} m/s, "
        f"seed {seed}\n\n" + md)
    print(md)
    if trajectories:
        save_trajectories(out_dir / "trajectories.npz", trajs, env)
    if figures:
        from . import plots

        plots.make_all(out_dir, trajs, env)
    return result
