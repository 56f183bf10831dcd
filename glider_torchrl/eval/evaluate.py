"""Decentralised evaluation on the paper's test (Sec. 5): trained actors and/or the classical baseline.

Only the actors are rebuilt, from `actors.pt`; each aircraft's action comes from its own actor on its own
observation, through the flight stack (planner switch, separation layer, then geofence) the checkpoint was trained
to fly with. Every policy flies the same scenarios (same seed, one cluster per round).
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.envs import Compose, TransformedEnv

from ..env.cluster import GliderClusterEnv
from ..env.decoded import Decode
from ..env.metrics import action_effort, fly_rounds, mission_summary, round_ci95, summarize, terminal_info
from ..guidance.conflict_map import ConflictMap
from ..guidance.policy import BASELINES, baseline_policy
from ..keys import DATALINK, FENCE, LATCH, MAP, OBS, RETARGETED, SEPARATED, SWITCH_ACTIVE
from ..onboard.stack import OnboardConfig, allocation, flight_stack
from ..rl.checkpoint import CheckpointError, flown_onboard, load_actors, resolve_checkpoint
from ..sim.config import ScenarioConfig, WindConfig
from .report import markdown_table, save_trajectories


def check_compatible(payload: dict, env, source: str) -> None:
    """env: the flight env (a TransformedEnv whose transforms give the conflict map the actors read, if any)."""
    plans = int(payload["actor"].get("map_plans", 0))
    if plans:
        spec = env.observation_spec
        have = int(spec[MAP].shape[-1]) if MAP in spec.keys(True) else 0
        if have != plans:
            raise CheckpointError(
                f"{source}: its actors read a conflict map {plans} wide; this flight stack gives {have}"
            )
    env = getattr(env, "base_env", env)
    n = payload["actor"]["n_agents"]
    if n != env.n_agents:  # load_actors(agents=...) rebuilds shared actors at the env's size
        raise CheckpointError(
            f"{source}: its actors were built for agents={n}, but the evaluation has "
            f"agents={env.n_agents}; load them with load_actors(..., agents={env.n_agents})"
        )
    if payload.get("layout_signature") != env.layout.signature():
        trained = (payload.get("env") or {}).get("wind_estimate")
        if payload.get("layout") == env.layout.to_list() and trained != env.cfg.wind_estimate:
            raise CheckpointError(
                f"{source} was trained on the wind cue env.wind_estimate={trained}; this env's is "
                f"{env.cfg.wind_estimate}: fly it with env.wind_estimate={trained}"
            )
        raise CheckpointError(
            f"{source} was trained on another observation layout ({payload.get('layout')}) than this env's "
            f"({env.layout.to_list()}); match env.neighbors/env.wind_cue/env.wind_estimate/env.arc_features to the "
            f"training config"
        )


@torch.no_grad()
def decision_latency_ms(policy, env: TransformedEnv, repeats: int = 200) -> float:
    """Median wall time (ms, CPU) of one decision for a whole cluster on random inputs: N observations in, N
    actions out, through the conflict map (where the actors read one), the policy and then the onboard layers of
    `env` (its transforms' inverse pass)."""
    base = env.base_env
    N = base.n_agents
    td = TensorDict(
        {OBS: torch.randn(1, N, base.obs_dim), LATCH: torch.zeros(1, N, 1, dtype=torch.bool)}, batch_size=[1]
    )
    if base.datalink is not None:
        td.set(DATALINK, torch.randn(1, N, base.datalink.width))

    features = [
        t for t in getattr(env.transform, "transforms", [env.transform]) if isinstance(t, (Decode, ConflictMap))
    ]

    def decide(x):
        for t in features:  # the decoded view and the features the actors read, computed onboard before they act
            x = t(x)
        return env.transform.inv(policy(x))

    for _ in range(10):
        decide(td.clone())
    times = []
    for _ in range(repeats):
        x = td.clone()
        t0 = time.perf_counter()
        decide(x)
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1000.0)


@torch.no_grad()
def fly(env: TransformedEnv, policy, seed: int) -> tuple[dict, dict]:
    """One round per cluster from the scenarios drawn under `seed`; returns the metrics and trajectories."""
    td = fly_rounds(env, policy, seed)
    terminal = terminal_info(td)
    traj = env.base_env.trajectory()
    miss = terminal["miss_km"].cpu()
    traj["miss_km"] = miss
    hit_km = env.base_env.reward_cfg.hit_km
    metrics = summarize(**terminal, hit_km=hit_km)
    metrics.update(action_effort(traj["action"][1:]))  # after the reset's entry: one row per decision
    metrics["density_per_1000km2"] = env.base_env.cfg.density
    metrics.update(
        mission_summary(
            traj["position"][-1, ..., :2],
            traj["lost"][-1],
            traj["target_set"],
            traj["target_values"],
            traj["target_index"],
            hit_km,
        )
    )
    if RETARGETED in td["next"].keys(True):  # in-flight reallocations (env.assignment=dynamic)
        flags = td.get(("next",) + RETARGETED).squeeze(-1)  # [B, T, N]
        metrics["reassignments_per_round"] = float(flags.any(-1).sum()) / flags.shape[0]
        metrics["retargeted_aircraft_per_round"] = float(flags.sum()) / flags.shape[0]
    if FENCE in td["next"].keys(True):
        metrics["geofence_override_share"] = float(td.get(("next",) + FENCE).float().mean())
    if SEPARATED in td["next"].keys(True):  # the separation layer's share of the flight, beside the switch's
        sep = td.get(("next",) + SEPARATED).squeeze(-1)  # [B, T, N]
        metrics["separation_decision_share"] = float(sep.float().mean())
        metrics["separation_share"] = float(sep.any(1).float().mean())
    if LATCH in td["next"].keys(True):  # aircraft the planner switch flew at one decision or more
        switched = td.get(("next",) + LATCH)[:, -1].squeeze(-1).cpu()
        traj["switched"] = switched
        metrics["switched_aircraft"] = int(switched.sum())
        metrics["switch_share"] = float(switched.float().mean())
        metrics["switch_decision_share"] = float(td.get(("next",) + SWITCH_ACTIVE).float().mean())
        metrics["switched_mean_miss_km"] = float(miss[switched].mean()) if bool(switched.any()) else None
        metrics["unswitched_mean_miss_km"] = float(miss[~switched].mean()) if not bool(switched.all()) else None
    return metrics, traj


def exported_flight(path: Path, scn: ScenarioConfig, wind_cfg, reward_cfg, seed: int, lose) -> tuple:
    """(env, policy, info) that fly an exported onboard step (deploy.step) on the CPU: the artefact decides every
    aircraft's action, switch and geofence on its own inputs; the policy only fills the action key."""
    from tensordict.nn import TensorDictModule

    from ..deploy.step import ExportedStep, load_step
    from ..keys import ACTION

    run, meta = load_step(path)
    if scn.assignment != "preassigned":
        raise CheckpointError(
            f"onboard_step={path}: the onboard step flies the preassigned targets; env.assignment="
            f"{scn.assignment} needs the eager flight stack"
        )
    base = GliderClusterEnv(scn, wind_cfg, reward_cfg, seed=seed, datalink=True, lose=lose)
    if meta.get("layout_signature") != base.layout.signature():
        raise CheckpointError(
            f"onboard_step={path} was exported for another observation layout "
            f"({meta.get('observation_layout')}) than this env's ({base.layout.to_list()})"
        )
    link = next(i for i in json.loads(meta["inputs"]) if i["name"] == "datalink")
    if link["shape"][-1] != base.datalink.width:
        raise CheckpointError(
            f"onboard_step={path} was exported for a datalink {link['shape'][-1]} wide (a cluster of "
            f"{json.loads(meta['scenario'])['agents']}); agents={scn.agents} gives "
            f"{base.datalink.width}: it flies clusters of its own size"
        )
    env = TransformedEnv(base, ExportedStep(run))
    fill = TensorDictModule(
        lambda obs: torch.zeros(obs.shape[:-1] + (1,), dtype=obs.dtype), in_keys=[OBS], out_keys=[ACTION]
    )
    return (
        env,
        fill,
        {
            "checkpoint": meta.get("source"),
            "onboard_step": str(path),
            "algo": meta.get("algo"),
            "trained_episodes": meta.get("episodes"),
            "onboard_layers": True,
        },
    )


BASELINE_LABELS = {
    "planner": "classical planner: range-excess law, shared intent to t_f, pass sense, 1 km",
    "law": "range-excess law on the observation (3 nearest neighbours), no intent",
    "dense": "classical planner, with the 0.6 km separation layer as its only reflex",
}


def paired_difference(learned: dict, baseline: dict) -> dict:
    """The learned policy's miss less the baseline's on the same scenarios (km): the mean over the aircraft both
    fly to t_f, and its 95% interval resampling whole rounds (env.metrics.round_ci95)."""
    diff = learned["miss_km"] - baseline["miss_km"]
    counted = ~(learned["lost"][-1].cpu() | baseline["lost"][-1].cpu())
    return {"mean": float(diff[counted].double().mean()), "ci95": round_ci95(diff, counted)}


def evaluate(
    env_cfg,
    wind_cfg: WindConfig,
    reward_cfg,
    *,
    policy: str,
    checkpoint,
    rounds: int,
    seed: int,
    out_dir: Path,
    report_path: Path | None = None,
    figures: bool = True,
    trajectories: bool = True,
    device="cpu",
    baseline: str = "planner",
    lose: tuple[int, float] | None = None,
    onboard_step: Path | None = None,
    onboard_cfg: OnboardConfig | None = None,
    latency_repeats: int = 200,
) -> dict:
    """env_cfg: a glider_torchrl.config.EnvConfig (the scenario); onboard_cfg: the onboard layers (default: the
    checkpoint's, those its actors were trained to fly with; OnboardConfig() without one); baseline: the name of
    the classical baseline (guidance.gains.BASELINES); lose: (k, t_s), k aircraft of each cluster lost at t_s
    (the same aircraft for every policy); onboard_step: an exported onboard step (deploy.step), flown as the
    learned policy in place of the checkpoint's actors and flight stack; latency_repeats: cluster decisions timed
    for `decision_latency_ms` (0: not timed, no latency in the report)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    scn: ScenarioConfig = replace(env_cfg.scenario(), clusters=int(rounds), record=True)
    onboard: OnboardConfig = onboard_cfg if onboard_cfg is not None else OnboardConfig()
    policies = {}
    if policy in ("learned", "both") and onboard_step is not None:
        policies["learned"] = exported_flight(onboard_step, scn, wind_cfg, reward_cfg, seed, lose)
    elif policy in ("learned", "both"):
        actor, payload = load_actors(checkpoint, device, agents=scn.agents)
        onboard = flown_onboard(payload, onboard_cfg)
        env = flight_stack(
            GliderClusterEnv(scn, wind_cfg, reward_cfg, device=device, seed=seed, datalink=onboard.datalink, lose=lose),
            onboard,
        )
        check_compatible(payload, env, str(resolve_checkpoint(checkpoint)))
        policies["learned"] = (
            env,
            actor,
            {
                "checkpoint": str(resolve_checkpoint(checkpoint)),
                "algo": payload.get("algo"),
                "trained_episodes": payload.get("episodes"),
                "trained_agents": payload.get("trained_agents", scn.agents),
                "onboard_layers": onboard.layers,
            },
        )
    if policy in ("baseline", "both"):  # the classical law flies its own layers, not the learned policy's
        # it observes every other aircraft of a cluster smaller than the actors' k, never a repeated one
        base_scn = replace(scn, neighbors=min(int(scn.neighbors), max(int(scn.agents) - 1, 0)))
        base = GliderClusterEnv(
            base_scn, wind_cfg, reward_cfg, device=device, seed=seed, datalink=BASELINES[baseline].intent, lose=lose
        )
        env = TransformedEnv(base, Compose(*allocation(base, onboard)))  # it allocates as the actors do
        policies["baseline"] = (
            env,
            baseline_policy(env, baseline),
            {"baseline": baseline, "law": BASELINE_LABELS[baseline], "onboard_layers": False},
        )
    scenario = {
        "env": asdict(env_cfg),
        "onboard": asdict(onboard),
        "wind": vars(wind_cfg),
        "reward": vars(reward_cfg),
        "seed": seed,
        "t_f_s": scn.t_f,
        "decisions": scn.steps,
        "yaw_rate_max_rad_s": scn.yaw_rate_max,
        "lose_aircraft": None if lose is None else list(lose),
        "torch_threads": torch.get_num_threads(),
    }
    reports, trajs = {}, {}
    for name, (env, pol, info) in policies.items():
        metrics, traj = fly(env, pol, seed)
        if latency_repeats > 0:
            metrics["decision_latency_ms"] = decision_latency_ms(
                pol.to("cpu") if device == "cpu" else pol, env, repeats=latency_repeats
            )
        reports[name] = {**metrics, "policy": name, **info, "scenario": scenario}
        trajs[name] = traj
    first = reports[next(iter(reports))]
    result = first if len(reports) == 1 else {"policies": reports, "rounds": first["rounds"], "agents": first["agents"]}
    if len(trajs) == 2:
        result["learned_minus_baseline_km"] = paired_difference(trajs["learned"], trajs["baseline"])
    report_path = Path(report_path) if report_path else out_dir / "report.json"
    report_path.parent.mkdir(parents=True, exist_ok=True)
    report_path.write_text(json.dumps(result, indent=2))
    md = markdown_table(reports, result.get("learned_minus_baseline_km"))
    (out_dir / "report.md").write_text(
        f"# Evaluation: {rounds} rounds x {scn.agents} aircraft, wind {wind_cfg.mode} up to {wind_cfg.max} m/s, "
        f"seed {seed}\n\n" + md
    )
    print(md)
    base = next(iter(policies.values()))[0].base_env
    if trajectories:
        save_trajectories(out_dir / "trajectories.npz", trajs, base)
    if figures:
        from . import plots

        plots.make_all(out_dir, trajs, base)
    return result
