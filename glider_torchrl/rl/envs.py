"""The training's envs: the training stack, and the in-training evaluation's fixed scenarios, flown in the default
flight and with the actors alone (`evaluate_actors`)."""

from __future__ import annotations

from dataclasses import replace

import torch

from ..env.cluster import GliderClusterEnv
from ..env.metrics import fly_rounds, rollout_metrics
from ..keys import LATCH
from ..onboard.stack import flight_stack, training_stack


def make_envs(cfg, device):
    """The training env (the geofence and its override cost around the world), the evaluation env (the flight
    stack: planner switch, separation layer, then geofence) on fixed scenarios of their own seed, and, where the
    switch flies, the same scenarios with the actors alone behind the geofence (what the actors keep apart
    themselves)."""
    scn = cfg.env.scenario()
    onboard = cfg.onboard
    train_scn = replace(
        scn, clusters=max(1, min(scn.clusters, cfg.episodes))
    )  # no more clusters than episodes asked for
    train = training_stack(
        GliderClusterEnv(train_scn, cfg.wind, cfg.reward, device=device, seed=cfg.seed, datalink=onboard.conflict_map),
        onboard,
    )

    def fixed_scenarios(datalink: bool) -> GliderClusterEnv:
        return GliderClusterEnv(
            replace(scn, clusters=cfg.eval.rounds),
            cfg.wind,
            cfg.reward,
            device=device,
            seed=cfg.eval.seed,
            datalink=datalink,
        )

    evaluation = flight_stack(fixed_scenarios(onboard.datalink), onboard)
    alone_onboard = replace(onboard, switch_m=0.0)
    alone = flight_stack(fixed_scenarios(alone_onboard.datalink), alone_onboard) if onboard.switch else None
    return train, evaluation, alone


@torch.no_grad()
def evaluate_actors(actor, eval_env, alone_env, seed: int, hit_km: float) -> dict:
    """The deterministic actors on the fixed evaluation scenarios of `seed`, in the default flight; where the
    planner switch flies, also the share of aircraft it flew and the actors' own figures with the geofence alone
    (alone_env)."""
    out = {}
    for suffix, env in (("", eval_env), ("_no_switch", alone_env)):
        if env is None:
            continue
        td = fly_rounds(env, actor, seed)  # the same fixed scenarios every time
        m = rollout_metrics(td, hit_km)
        if not suffix:
            out.update(m)
            if ("next",) + LATCH in td.keys(True):
                out["switch_share"] = float(td.get(("next",) + LATCH)[:, -1].float().mean())
        else:
            out.update(
                {
                    f"{k}{suffix}": m[k]
                    for k in (
                        "mean_miss_km",
                        "hit_rate",
                        "collisions",
                        "out_of_area",
                        "tail_share",
                        "tail_add_km",
                        "body_mean_km",
                    )
                }
            )
    return out
