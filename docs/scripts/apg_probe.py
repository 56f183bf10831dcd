"""Probe: an analytic policy gradient through the simulator (SHAC's route, Xu et al. 2022, over the whole flight)
on a fresh bounded residual of a checkpoint's clone, the MADDPG stage's actor.

The dynamics, the reward (Eqs. 4-10) and the observation are torch, so the return of a batch of episodes is
differentiable in the residual's weights through every step; the conflict map (a planner's argmin) and the
onboard layers' overrides pass no gradient. The loss is minus the mean return of every aircraft plus a smooth
separation term, w_sep (1 - d / 2R)^2 per pair closer than twice the collision radius R.

  python docs/scripts/apg_probe.py CKPT OUT.pt [--iters 50] [--clusters 64] [--lr 1e-4]   # train, log JSON lines
  python docs/scripts/apg_probe.py CKPT - --check                                          # the line search

--check asks whether the gradient predicts the return at all: on one fixed batch, the loss after a step of
eta along the normalised gradient against the first-order prediction -eta |g|.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import replace

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from glider_torchrl.checks import from_mapping
from glider_torchrl.config import EnvConfig
from glider_torchrl.env.cluster import GliderClusterEnv
from glider_torchrl.env.metrics import rollout_metrics
from glider_torchrl.env.reward import RewardConfig
from glider_torchrl.keys import ACTION, REWARD
from glider_torchrl.onboard.layer import ActionLayer
from glider_torchrl.onboard.stack import OnboardConfig, flight_stack, training_stack
from glider_torchrl.rl.checkpoint import load_actors
from glider_torchrl.rl.models import ResidualActor, make_actor, residual_on
from glider_torchrl.sim.config import WindConfig

STATE = ("x", "y", "phi", "r", "z", "min_sep", "d_prev", "a_prev")  # the env's differentiable state


def passing_inv_call(self, tensordict):
    """ActionLayer's inverse pass with a gradient where the layer leaves the action as it is."""
    a = tensordict.get(ACTION).squeeze(-1)
    with torch.no_grad():
        new, flags = self.rewrite(tensordict, a.detach())
    tensordict.set(ACTION, torch.where(new == a.detach(), a, new).unsqueeze(-1))
    for k, v in flags.items():
        tensordict.set(k, v.unsqueeze(-1))
    return tensordict


def residual_forward(self, obs, conflict_map=None):
    """ResidualActor.forward with the frozen clone's input gradient kept (the closed loop's feedback)."""
    clone = self.base(obs, conflict_map)
    return (clone + self.authority * torch.tanh(self.preact(obs, conflict_map))).clamp(-1.0, 1.0)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("checkpoint")
    p.add_argument("out")
    p.add_argument("--iters", type=int, default=50)
    p.add_argument("--clusters", type=int, default=64)
    p.add_argument("--lr", type=float, default=1e-4)
    p.add_argument("--w_sep", type=float, default=1.0)
    p.add_argument("--authority", type=float, default=0.15)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--eval_every", type=int, default=10)
    p.add_argument("--eval_rounds", type=int, default=40)
    p.add_argument("--check", action="store_true")
    a = p.parse_args()
    ActionLayer._inv_call, ResidualActor.forward = passing_inv_call, residual_forward
    torch.manual_seed(a.seed)
    torch.set_num_threads(1)
    loaded, payload = load_actors(a.checkpoint)
    base_spec = {k: v for k, v in payload["actor"].items() if k != "residual"}
    base = make_actor(base_spec)
    base.module.load_state_dict(
        (loaded.module.base if payload["actor"].get("residual") else loaded.module).state_dict()
    )
    spec = dict(base_spec, residual={"hidden": 128, "depth": 2, "authority": a.authority})
    actor, spec = residual_on(base, spec)
    env_cfg = from_mapping(EnvConfig, payload["env"], ignore_unknown=True)
    scn = replace(env_cfg.scenario(), clusters=a.clusters, compile=False)
    onboard, rc, wind = (
        from_mapping(OnboardConfig, payload["onboard"]),
        from_mapping(RewardConfig, payload["reward"], ignore_unknown=True),
        from_mapping(WindConfig, payload["wind"], ignore_unknown=True),
    )
    env = training_stack(GliderClusterEnv(scn, wind, rc, seed=a.seed + 1, datalink=True), onboard)
    world = env.base_env
    params = [q for q in actor.parameters() if q.requires_grad]
    R = world.cfg.collision_radius

    def episode(seed=None):
        for k in STATE:  # a new graph per batch
            setattr(world, k, getattr(world, k).detach())
        world._wind_cache = None
        if seed is not None:
            env.set_seed(seed)
        td, ret, sep = env.reset(), 0.0, 0.0
        for _ in range(world.max_steps):
            td = env.step(actor(td))
            ret = ret + td.get(("next",) + REWARD).squeeze(-1)
            dx, dy = world.x.unsqueeze(-1) - world.x.unsqueeze(-2), world.y.unsqueeze(-1) - world.y.unsqueeze(-2)
            d = torch.sqrt(dx * dx + dy * dy + 1.0) + torch.eye(world.n_agents) * 1e9
            sep = sep + torch.relu(1.0 - d / (2 * R)).pow(2).sum(-1)
            td = td.get("next")
        miss = td.get(("agents", "info", "distance_km")).squeeze(-1).detach()
        return (-ret + a.w_sep * sep).mean(), miss, float(sep.mean())

    if a.check:
        loss, miss, _ = episode(123)
        loss.backward()
        g = [q.grad.clone() for q in params]
        gn = math.sqrt(sum(float((x * x).sum()) for x in g))
        start = [q.detach().clone() for q in params]
        print(json.dumps({"eta": 0, "loss": float(loss), "mean_miss_km": float(miss.mean()), "grad_norm": gn}))
        for eta in (1e-4, 3e-4, 1e-3, 3e-3, 1e-2):
            with torch.no_grad():
                for q, s, gg in zip(params, start, g):
                    q.copy_(s - eta * gg / gn)
                l1, m1, _ = episode(123)
            print(
                json.dumps(
                    {
                        "eta": eta,
                        "loss_change": float(l1 - loss),
                        "predicted": -eta * gn,
                        "mean_miss_km": float(m1.mean()),
                    }
                )
            )
        return

    ev = flight_stack(
        GliderClusterEnv(replace(scn, clusters=a.eval_rounds), wind, rc, seed=10000, datalink=True),
        replace(onboard, switch_m=0.0),
    )

    def fixed_eval() -> dict:  # the actors alone behind the geofence, the same rounds every time
        ev.set_seed(10000)
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            m = rollout_metrics(ev.rollout(world.max_steps, actor, break_when_any_done=False), rc.hit_km)
        return {f"eval_{k}": m[k] for k in ("mean_miss_km", "body_mean_km", "tail_share", "collisions", "hit_rate")}

    opt = torch.optim.Adam(params, lr=a.lr)
    for it in range(a.iters):
        t0 = time.perf_counter()
        loss, miss, sep = episode()
        opt.zero_grad()
        loss.backward()
        gn = float(torch.nn.utils.clip_grad_norm_(params, float("inf")))
        if math.isfinite(gn):
            opt.step()
        row = {
            "iteration": it,
            "s": round(time.perf_counter() - t0, 1),
            "loss": float(loss),
            "mean_miss_km": float(miss.mean()),
            "body_mean_km": float(miss[miss <= 1].mean()),
            "tail_share": float((miss > 1).float().mean()),
            "separation_term": sep,
            "grad_norm": gn,
        }
        if it % a.eval_every == 0 or it == a.iters - 1:
            row.update(fixed_eval())
        print(json.dumps(row), flush=True)
    torch.save({**payload, "actor": spec, "state_dict": {k: v.detach() for k, v in actor.state_dict().items()}}, a.out)


if __name__ == "__main__":
    main()
