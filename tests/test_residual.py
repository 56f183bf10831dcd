"""The default recipe (teacher=planner): a bounded correction of the planner's own action, trained by MADDPG."""

from __future__ import annotations

import json
from dataclasses import replace

import torch
from torchrl.envs import Compose, TransformedEnv

from glider_torchrl.config import compose, to_object
from glider_torchrl.deploy.export import OnboardActor
from glider_torchrl.env.cluster import GliderClusterEnv
from glider_torchrl.eval.evaluate import fly, load_actors
from glider_torchrl.guidance.conflict_map import choice_action
from glider_torchrl.guidance.policy import baseline_policy
from glider_torchrl.keys import ACTION, MAP, OBS
from glider_torchrl.onboard.stack import OnboardConfig, flight_stack
from glider_torchrl.rl.models import PlannerResidual, actor_spec_dict, make_actor
from glider_torchrl.rl.trainer import Trainer

TINY = ["experiment=tiny", "logger=none", "progress=false", "device=cpu"]


def tiny_config(*extra):
    """TINY with `extra`; an experiment= in extra replaces TINY's preset."""
    mine = any(e.startswith("experiment=") for e in extra)
    return to_object(compose("train", [o for o in TINY if not (mine and o.startswith("experiment="))] + list(extra)))


def planner_env(clusters=3, agents=4, seed=3, **onboard):
    cfg = tiny_config(f"agents={agents}")
    scn = replace(cfg.env.scenario(), clusters=clusters, record=True)
    ob = OnboardConfig(conflict_map=True, planner_choice=True, compile=False, **({"switch_m": 0.0} | onboard))
    return flight_stack(GliderClusterEnv(scn, cfg.wind, cfg.reward, seed=seed, datalink=True), ob), cfg


def correction(env, authority=0.3, std=0.0):
    """A correction of the planner for `env`; std > 0: its weights drawn from N(0, std), far from the untrained zero."""
    plans = int(env.observation_spec[MAP].shape[-1])
    spec = actor_spec_dict(
        env.base_env.obs_dim, env.base_env.n_agents, 16, 2, True, "relu", map_plans=plans, planner_authority=authority
    )
    actor = make_actor(spec)
    if std > 0:
        with torch.no_grad():
            for p in actor.module.mlp.parameters():
                p.normal_(0.0, std)
    return actor, spec


def test_the_default_recipe_is_a_correction_of_the_planner():
    cfg = to_object(compose("train", []))
    assert cfg.teacher.name == "planner" and not cfg.teacher.imitates
    assert cfg.onboard.conflict_map and cfg.onboard.planner_choice and cfg.algo.residual_authority > 0


def test_untrained_correction_flies_exactly_the_planner():
    """The correction's output layer starts at zero: the actors fly the classical planner's own decisions, so
    the same scenarios end at the same misses as policy=baseline (its own env, no onboard layer)."""
    env, cfg = planner_env()
    actor, _ = correction(env)
    m, traj = fly(env, actor, seed=5)
    base = TransformedEnv(GliderClusterEnv(env.base_env.cfg, cfg.wind, cfg.reward, seed=3, datalink=True), Compose())
    mb, trajb = fly(base, baseline_policy(base, "planner"), seed=5)
    assert torch.equal(traj["action"], trajb["action"])
    assert m["mean_miss_km"] == mb["mean_miss_km"] and m["collisions"] == mb["collisions"]


def test_the_maps_choice_is_the_planners_action_on_each_aircrafts_own_rows():
    env, _ = planner_env()
    td = env.reset()
    want = baseline_policy(env, "planner")(td.select(OBS, ("agents", "datalink")).clone()).get(ACTION).squeeze(-1)
    assert torch.equal(choice_action(td.get(MAP)), want)


def test_the_correction_is_bounded_by_its_authority_and_the_action_range():
    env, _ = planner_env()
    actor, _ = correction(env, authority=0.25, std=3.0)  # saturated
    td = env.reset()
    a = actor(td.clone()).get(ACTION).squeeze(-1)
    base = choice_action(td.get(MAP))
    assert (a - base).abs().max() <= 0.25 + 1e-6 and a.abs().max() <= 1.0
    assert (a - base).abs().max() > 0.2  # it does move the action


def test_each_aircrafts_action_reads_its_own_rows_only():
    env, _ = planner_env()
    actor, _ = correction(env, std=0.5)
    td = env.reset()
    a = actor(td.clone()).get(ACTION)
    other = td.clone()
    other.set(OBS, torch.cat([td.get(OBS)[:, :1], torch.randn_like(td.get(OBS)[:, 1:])], 1))
    other.set(MAP, torch.cat([td.get(MAP)[:, :1], torch.randn_like(td.get(MAP)[:, 1:])], 1))
    b = actor(other).get(ACTION)
    assert torch.equal(a[:, 0], b[:, 0]) and not torch.equal(a[:, 1:], b[:, 1:])


def test_the_exported_actor_computes_the_eager_one():
    env, _ = planner_env()
    actor, _ = correction(env, std=0.5)
    td = env.reset()
    obs, cmap = td.get(OBS), td.get(MAP)
    plain = OnboardActor(actor.module)
    assert isinstance(actor.module, PlannerResidual)
    torch.testing.assert_close(plain(obs, cmap), actor(td.clone()).get(ACTION))


def test_a_checkpoint_flies_back_with_the_planners_choice_in_its_map(tmp_path):
    tr = Trainer(tiny_config("episodes=4", "eval.interval=0"), tmp_path)
    assert isinstance(tr.actor.module, PlannerResidual) and tr.teacher is None and tr.teacher_rounds == 0
    final = tr.train()
    assert final["planner"]["mean_miss_km"] is not None  # the curve's first point: the planner's line
    actor, payload = load_actors(tmp_path / "actors.pt")
    assert payload["actor"]["planner_authority"] == tr.cfg.algo.residual_authority
    assert isinstance(actor.module, PlannerResidual)


def effort_after_training(run, k2: float) -> float:
    """A tiny run whose correction may take the whole action range, with Eq. 7's control term r_u the only reward
    (every other term and the miss's weights at 0), under the weight K2; the final evaluation's control effort
    (mean |a| + |a - a_prev| as flown). The pull of actor_preact_reg to the planner stays, so the weight sets how far
    the correction goes."""
    cfg = tiny_config(
        f"reward.K2={k2}",
        "episodes=32",
        "teacher.critic_warmup_episodes=8",
        "algo.lr_actor=1e-3",
        "algo.residual_authority=1.0",
        "algo.updates_per_iter=32",
        "algo.actor_preact_reg=0.1",
        "reward.K1=0",
        "reward.K=0",
        "reward.M=0",
        "reward.terminal_gain=0",
        "reward.r_a=0",
        "reward.w_override=0",
        "eval.interval=0",
        "seed=1",
    )
    Trainer(cfg, run).train()
    return json.loads((run / "final.json").read_text())["control_effort"]


def test_a_heavier_control_weight_trains_a_correction_that_spends_less(tmp_path):
    """Eq. 7 steers: on the same seed, scenarios and budget, the correction trained under K2 = 5 flies with less
    control effort than the one trained under K2 = 0.1, by more than a twentieth."""
    light, heavy = (effort_after_training(tmp_path / f"k2_{k2}", k2) for k2 in (0.1, 5.0))
    assert heavy < 0.95 * light, (light, heavy)
