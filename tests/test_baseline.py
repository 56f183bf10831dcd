"""Tests of the classical range-excess-matching guidance law (glider_torchrl.baseline)."""
import math

import pytest
import torch
from tensordict.nn import TensorDictModule

from glider_torchrl.baseline import RangeExcessGuidance, arc_half_angle, make_baseline_policy
from glider_torchrl.env import GliderClusterEnv, layout_slices


def _final_info(env, policy):
    with torch.no_grad():
        td = env.rollout(env.max_steps, policy)
    assert td.batch_size[-1] == env.max_steps
    return td["next", "agents", "info"][:, -1]


def _module(fn):
    return TensorDictModule(fn, in_keys=[("agents", "observation")], out_keys=[("agents", "action")])


def test_arc_half_angle_inverts_theta_over_sin():
    theta = torch.linspace(1e-3, 3.0, 200)
    q = theta / torch.sin(theta)
    assert torch.allclose(arc_half_angle(q), theta, atol=2e-4)
    assert torch.all(arc_half_angle(torch.tensor([0.5, 1.0])) == 0)


def test_shape_bounds_and_leading_dims():
    env = GliderClusterEnv({"agents": 5, "clusters": 3}, {"max": 30}, seed=0)
    law = RangeExcessGuidance(env.cfg, env.layout)
    obs = env.reset()["agents", "observation"]
    a = law(obs)
    assert a.shape == (3, 5, 1)
    assert torch.isfinite(a).all() and a.abs().max() <= 1.0
    stacked = torch.stack([obs, obs])  # any leading dims: [2, B, N, obs_dim]
    torch.testing.assert_close(law(stacked)[1], a, atol=1e-5, rtol=1e-5)  # reduction order may differ
    with pytest.raises(ValueError):
        law(obs[..., :-1])
    with pytest.raises(ValueError):
        RangeExcessGuidance(env.cfg, env.layout, no_such_gain=1.0)


def test_action_of_an_aircraft_depends_only_on_its_own_row():
    env = GliderClusterEnv({"agents": 6, "clusters": 4}, {"max": 30}, seed=1)
    law = RangeExcessGuidance(env.cfg, env.layout)
    td = env.reset()
    for _ in range(5):  # a state with non-zero yaw rates and neighbours nearby
        td["agents", "action"] = law(td["agents", "observation"])
        td = env.step(td)["next"]
    obs = td["agents", "observation"]
    a = law(obs)
    gen = torch.Generator().manual_seed(0)
    for j in range(env.n_agents):
        other = obs.clone()
        other[:, j] = other[:, j] + 0.3 * torch.randn(other[:, j].shape, generator=gen)
        b = law(other)
        keep = torch.ones(env.n_agents, dtype=torch.bool)
        keep[j] = False
        assert torch.equal(b[:, keep], a[:, keep])
        assert not torch.equal(b[:, j], a[:, j])


def test_rollout_hits_targets_where_doing_nothing_fails():
    cfg = ({"agents": 4, "clusters": 8}, {"mode": "none"})
    env = GliderClusterEnv(*cfg, seed=0)
    info = _final_info(env, make_baseline_policy(env))
    miss = info["distance_km"]
    assert miss.median() < 0.1 and miss.mean() < 2.0
    assert (info["out_of_area"] == 0).all()
    idle = GliderClusterEnv(*cfg, seed=0)  # same scenarios, action 0
    idle_miss = _final_info(idle, _module(lambda o: torch.zeros(*o.shape[:-1], 1)))["distance_km"]
    assert idle_miss.mean() > 20.0 and idle_miss.median() > 10 * miss.median() + 5.0


def test_wind_cue_improves_accuracy_in_constant_wind():
    cfg = ({"agents": 4, "clusters": 8}, {"mode": "constant", "max": 30})
    env = GliderClusterEnv(*cfg, seed=1)
    with_cue = _final_info(env, make_baseline_policy(env))["distance_km"]
    blind_env = GliderClusterEnv(*cfg, seed=1)  # same scenarios and winds
    law = RangeExcessGuidance(blind_env.cfg, blind_env.layout)
    cue = law.sl["wind_cue"]

    def blind(o):
        o = o.clone()
        o[..., cue] = 0.0
        return law(o)

    without = _final_info(blind_env, _module(blind))["distance_km"]
    assert with_cue.median() < 0.1
    assert without.median() > with_cue.median() + 0.1
    assert without.mean() > with_cue.mean()


def test_layouts_without_wind_cue_or_neighbours():
    env = GliderClusterEnv({"agents": 1, "clusters": 2, "neighbors": 0, "wind_cue": False}, {"max": 30}, seed=2)
    law = RangeExcessGuidance(env.cfg, env.layout)
    a = law(env.reset()["agents", "observation"])
    assert a.shape == (2, 1, 1) and torch.isfinite(a).all()


def test_separation_layer_resolves_a_head_on_conflict():
    """Two aircraft 12 km apart nose to nose with a 300 m lateral offset, both flying straight: a pass
    through the 500 m radius after about 9 s. The separation layer on top of that straight "plan"
    turns both to the right (rules of the air) and they pass clear; straight on, they do not."""
    env = GliderClusterEnv({"agents": 2, "clusters": 1, "neighbors": 1}, {"mode": "none"}, seed=0)
    scn = env.sample_scenario()
    scn.update(x0=torch.tensor([[30000.0, 42000.0]]), y0=torch.tensor([[40000.0, 40300.0]]),
               phi0=torch.tensor([[0.0, torch.pi]]), xf=torch.tensor([[90000.0, 5000.0]]),
               yf=torch.tensor([[40000.0, 40300.0]]))
    law = RangeExcessGuidance(env.cfg, env.layout, sep_m=800.0)
    law.debug = {}

    def straight(obs):
        return torch.zeros(obs.shape[:-1] + (1,))

    def straight_but_separated(obs):
        return law._separate(law._state(obs), obs, torch.zeros(obs.shape[:-1])).unsqueeze(-1)

    td = env.load_scenario(scn)
    first = straight_but_separated(td["agents", "observation"])
    assert law.debug["separate"].all() and torch.all(first < 0)  # both see it and both turn right
    seps = {}
    for name, fn in (("straight", straight), ("separated", straight_but_separated)):
        td = env.load_scenario(scn)
        with torch.no_grad():
            for _ in range(10):  # 20 s: past the crossing
                td["agents", "action"] = fn(td["agents", "observation"])
                nxt, td = env.step_and_maybe_reset(td)
        seps[name] = float(nxt["next", "agents", "info", "min_separation_km"].min())
    assert seps["straight"] < 0.5 < seps["separated"]


def _fly_zero_actions(env, scn, steps):
    """Zero actions from scenario `scn`; returns the last "next" info of the rollout."""
    td = env.load_scenario(scn)
    with torch.no_grad():
        for _ in range(steps):
            td["agents", "action"] = torch.zeros(1, env.n_agents, 1)
            nxt, td = env.step_and_maybe_reset(td)
    return nxt["next", "agents", "info"]


@pytest.mark.parametrize("shield", [False, True])
def test_env_shield_keeps_a_straight_flying_pair_apart(shield):
    """The head-on pair above, flown by a policy that always commands 0: only env.shield=true
    (the law's safety layers acting on every action inside the env) keeps the 500 m radius."""
    env = GliderClusterEnv({"agents": 2, "clusters": 1, "neighbors": 1, "shield": shield}, {"mode": "none"}, seed=0)
    scn = env.sample_scenario()
    scn.update(x0=torch.tensor([[30000.0, 42000.0]]), y0=torch.tensor([[40000.0, 40300.0]]),
               phi0=torch.tensor([[0.0, torch.pi]]), xf=torch.tensor([[90000.0, 5000.0]]),
               yf=torch.tensor([[40000.0, 40300.0]]))
    info = _fly_zero_actions(env, scn, 10)
    sep = float(info["min_separation_km"].min())
    assert (sep > 0.5) if shield else (sep < 0.5)
    assert bool((info["collisions"] > 0).any()) != shield


@pytest.mark.parametrize("shield", [False, True])
def test_env_shield_geofence_turns_back_before_the_edge(shield):
    """One aircraft 20 km from the east edge flying straight at it: with zero commands it leaves
    the task space within 30 s; with the shield the geofence turns it back and it stays inside."""
    env = GliderClusterEnv({"agents": 1, "clusters": 1, "neighbors": 0, "shield": shield}, {"mode": "none"}, seed=0)
    scn = env.sample_scenario()
    scn.update(x0=torch.tensor([[85000.0]]), y0=torch.tensor([[37500.0]]), phi0=torch.tensor([[0.0]]),
               xf=torch.tensor([[60000.0]]), yf=torch.tensor([[37500.0]]))
    info = _fly_zero_actions(env, scn, 25)
    assert float(info["out_of_area"].max()) == (0.0 if shield else 1.0)
    assert float(env.x.max()) < 105000.0 or not shield


def test_shield_override_penalty_is_paid_on_the_overridden_steps_only():
    """reward.w_override: on the head-on pair above, r_s is -w_override exactly on the steps where the
    shield changed an aircraft's zero command (its action differs from 0), and 0 on the others."""
    env = GliderClusterEnv({"agents": 2, "clusters": 1, "neighbors": 1, "shield": True}, {"mode": "none"},
                           {"w_override": 1.5}, seed=0)
    scn = env.sample_scenario()
    scn.update(x0=torch.tensor([[30000.0, 42000.0]]), y0=torch.tensor([[40000.0, 40300.0]]),
               phi0=torch.tensor([[0.0, torch.pi]]), xf=torch.tensor([[90000.0, 5000.0]]),
               yf=torch.tensor([[40000.0, 40300.0]]))
    td = env.load_scenario(scn)
    paid, acted = [], []
    with torch.no_grad():
        for _ in range(10):
            obs = td["agents", "observation"]
            acted.append(env._shield.shield(obs, torch.zeros(1, 2)).abs() > 1e-6)  # what the shield will do
            td["agents", "action"] = torch.zeros(1, 2, 1)
            nxt, td = env.step_and_maybe_reset(td)
            paid.append(nxt["next", "agents", "info", "r_s"].squeeze(-1))
    paid, acted = torch.stack(paid), torch.stack(acted)
    assert bool(acted.any()) and not bool(acted.all())
    torch.testing.assert_close(paid, torch.where(acted, -1.5, 0.0))


def test_geofence_leaves_a_safe_action_alone():
    env = GliderClusterEnv({"agents": 1, "clusters": 1, "neighbors": 0}, {"mode": "none"}, seed=0)
    scn = env.sample_scenario()
    scn.update(x0=torch.tensor([[50000.0]]), y0=torch.tensor([[37500.0]]), phi0=torch.tensor([[0.0]]))
    td = env.load_scenario(scn)
    law = RangeExcessGuidance(env.cfg, env.layout, fence_m=1000.0)
    a = torch.tensor([[0.37]])
    assert torch.equal(law.shield(td["agents", "observation"], a), a)  # 55 km from the east edge


@pytest.mark.parametrize("t_go,overrides", [(100.0, True), (15.0, True), (10.0, False)])
def test_geofence_looks_no_further_than_t_f(t_go, overrides):
    """8 km from the east edge, flying straight at it with 2 s of room to spare per km: a full-rate
    turn cannot keep 1 km from the edge within 40 s, so with most of the flight left the geofence acts.
    With t_go = 10 s the flight ends 6.8 km on, 1.2 km inside: nothing to protect, so it does not;
    with t_go = 15 s the aircraft would leave before t_f, so it does."""
    env = GliderClusterEnv({"agents": 1, "clusters": 1, "neighbors": 0}, {"mode": "none"}, seed=0)
    scn = env.sample_scenario()
    scn.update(x0=torch.tensor([[97000.0]]), y0=torch.tensor([[37500.0]]), phi0=torch.tensor([[0.0]]))
    obs = env.load_scenario(scn)["agents", "observation"].clone()
    sl, _ = layout_slices(env.layout)
    obs[..., sl["time_to_go"]] = t_go / env.cfg.t_f
    law = RangeExcessGuidance(env.cfg, env.layout, fence_m=1000.0)
    a = law.shield(obs, torch.zeros(1, 1))
    assert bool((a.abs() > 0).all()) == overrides


def _pair(x0, y0, phi0, xf, yf, **env):
    """A two-aircraft cluster in still air, loaded with these start states and targets (m, rad)."""
    env = GliderClusterEnv({"agents": 2, "clusters": 1, "neighbors": 1, **env}, {"mode": "none"}, seed=0)
    scn = env.sample_scenario()
    t = lambda v: torch.tensor([v], dtype=torch.float32)  # noqa: E731
    scn.update(x0=t(x0), y0=t(y0), phi0=t(phi0), xf=t(xf), yf=t(yf))
    return env, scn


def _fly(env, scn, fn, steps):
    """Commands fn(observation [1, 2, obs_dim]) -> [1, 2] for `steps` decisions; the last info."""
    td = env.load_scenario(scn)
    with torch.no_grad():
        for _ in range(steps):
            td["agents", "action"] = fn(td["agents", "observation"]).unsqueeze(-1)
            nxt, td = env.step_and_maybe_reset(td)
    return nxt["next", "agents", "info"]


def _deconflicted_straight(law):
    return lambda obs: law._deconflict(law._state(obs), obs, torch.zeros(obs.shape[:-1]))


def test_deconfliction_resolves_a_crossing_it_sees_coming():
    """Two aircraft on straight tracks crossing at 90 deg, both 12 km from the crossing point: they
    meet there after 17.6 s. The look-ahead deconfliction (dc_m = 800 m over 20 s) sees it from the
    first decision, where the 10 s separation layer does not yet; flown straight they pass through
    the 500 m radius, deconflicted they stay apart."""
    env, scn = _pair([38000.0, 50000.0], [30000.0, 18000.0], [0.0, math.pi / 2], [95000.0, 50000.0],
                     [30000.0, 70000.0])
    law = RangeExcessGuidance(env.cfg, env.layout, dc_m=800.0)
    law.debug = {}
    obs = env.load_scenario(scn)["agents", "observation"]
    law._deconflict(law._state(obs), obs, torch.zeros(1, 2))
    assert law.debug["deconflict"].all()
    sep = RangeExcessGuidance(env.cfg, env.layout, sep_m=800.0)
    sep.debug = {}
    sep._separate(sep._state(obs), obs, torch.zeros(1, 2))
    assert not sep.debug["separate"].any()  # 17.6 s ahead: beyond the separation layer's 10 s
    straight = _fly(env, scn, lambda obs: torch.zeros(obs.shape[:-1]), 15)
    flown = _fly(env, scn, _deconflicted_straight(law), 15)
    assert float(straight["min_separation_km"].min()) < 0.5 < float(flown["min_separation_km"].min())


def test_deconfliction_leaves_clear_traffic_alone():
    """Opposite parallel tracks 3 km apart (closest approach 3 km) and a crossing 40 s ahead (beyond
    the 20 s look-ahead): no action is changed at any decision."""
    law_acts = []
    for ys, phis, xs in (([30000.0, 33000.0], [0.0, math.pi], [30000.0, 50000.0]),
                         ([30000.0, 2800.0], [0.0, math.pi / 2], [30000.0, 57200.0])):
        env, scn = _pair(xs, ys, phis, [95000.0, 5000.0], [ys[0], 70000.0])
        law = RangeExcessGuidance(env.cfg, env.layout, dc_m=800.0)
        law.debug = {}
        a = torch.tensor([[0.3, -0.2]])
        td = env.load_scenario(scn)
        with torch.no_grad():
            for _ in range(5):
                obs = td["agents", "observation"]
                torch.testing.assert_close(law._deconflict(law._state(obs), obs, a), a)
                law_acts.append(law.debug["deconflict"])
                td["agents", "action"] = a.unsqueeze(-1)
                _, td = env.step_and_maybe_reset(td)
    assert not torch.stack(law_acts).any()


def test_deconfliction_turns_to_the_side_that_keeps_the_target_reachable():
    """The crossing of test_deconfliction_resolves_a_crossing_it_sees_coming, with aircraft 0's target
    30 deg to its left and only 1.1 km of range excess: a right turn away from its target would spend
    the excess the target needs, so it resolves the conflict with a left turn (a > 0), and hits."""
    d = 68000.0 / 1.017  # m: 100 s at 680 m/s is 68 km of path, 1.7 % more than the distance
    xf0, yf0 = 38000.0 + d * math.cos(math.pi / 6), 30000.0 + d * math.sin(math.pi / 6)
    env, scn = _pair([38000.0, 50000.0], [30000.0, 18000.0], [0.0, math.pi / 2], [xf0, 50000.0],
                     [yf0, 70000.0])
    law = RangeExcessGuidance(env.cfg, env.layout, dc_m=800.0)
    obs = env.load_scenario(scn)["agents", "observation"]
    assert float(law._deconflict(law._state(obs), obs, torch.zeros(1, 2))[0, 0]) > 0
    # over the classical planner without its own avoidance: apart, and aircraft 0 still hits
    planner = RangeExcessGuidance(env.cfg, env.layout, dc_m=800.0, avoid_m=0.0, escape_m=0.0, sep_m=0.0)
    info = _fly(env, scn, lambda obs: planner(obs).squeeze(-1), env.max_steps)
    assert float(info["min_separation_km"].min()) > 0.5
    assert float(info["distance_km"][0, 0]) < 1.0


@pytest.mark.parametrize("action", [0.4, -1.0])
def test_geofence_prediction_matches_the_env_flying_the_same_commands(action):
    """The geofence's predicted edge margins (all 1 s instants at once, closed-form heading) against
    the env itself flying the same four options in still air: the action for one 2 s decision then
    full left (+1) or right (-1), and full left or right from now, for 60 s. The minimum distance to
    an edge over the flown track agrees within 30 m (the env integrates position by RK4 over 2 s,
    the geofence by 1 s chords; its margin is checked at the 1 s instants, the env's at 2 s)."""
    env = GliderClusterEnv({"agents": 1, "clusters": 1, "neighbors": 0}, {"mode": "none"}, seed=0)
    scn = env.sample_scenario()
    scn.update(x0=torch.tensor([[60000.0]]), y0=torch.tensor([[20000.0]]), phi0=torch.tensor([[-1.2]]))
    obs = env.load_scenario(scn)["agents", "observation"]
    law = RangeExcessGuidance(env.cfg, env.layout, fence_m=500.0, fence_s=60.0)
    law.debug = {}
    law._geofence(law._state(obs), torch.tensor([[action]]))
    predicted = law.debug["fence_margin"][0, 0]  # [4] m
    for k, commands in enumerate(([action] + [1.0] * 29, [action] + [-1.0] * 29, [1.0] * 30, [-1.0] * 30)):
        td = env.load_scenario(scn)
        gaps = []
        with torch.no_grad():
            for u in commands:
                td["agents", "action"] = torch.tensor([[[u]]])
                _, td = env.step_and_maybe_reset(td)
                gaps.append(min(float(env.x), 105000.0 - float(env.x), float(env.y), 75000.0 - float(env.y)))
        assert abs(min(gaps) - float(predicted[k])) < 30.0, (k, min(gaps), float(predicted[k]))


def _crossing_45(lag_m=0.0, **env):
    """Aircraft 0 flies east, aircraft 1 north-east (45 deg), each with its target exactly 68 km (v t_f)
    straight ahead, so that the law flies both straight (no range excess); flown straight they reach
    the crossing point (50, 40) km together after 40 s, or aircraft 1 `lag_m` behind."""
    c45 = math.cos(math.pi / 4)
    x1, y1 = 50000.0 - (27200.0 + lag_m) * c45, 40000.0 - (27200.0 + lag_m) * c45
    return _pair([22800.0, x1], [40000.0, y1], [0.0, math.pi / 4], [90800.0, x1 + 68000.0 * c45],
                 [40000.0, y1 + 68000.0 * c45], neighbor_intent=True, **env)


def _switched_law(env, law):
    """The classical law without any avoidance of its own (it flies _crossing_45 straight), under `law`'s
    shield layers."""
    plain = RangeExcessGuidance(env.cfg, env.layout, avoid_m=0.0, escape_m=0.0, sep_m=0.0)
    return lambda obs: law.shield(obs, plain(obs).squeeze(-1))


def test_planner_switch_resolves_a_crossing_40_s_ahead():
    """The crossing of _crossing_45 is 40 s ahead: beyond the 20 s deconfliction, inside the planner
    switch's look-ahead to t_f. Flown by the law without avoidance the pair passes through the 500 m
    radius; with the switch over that law both aircraft are overridden at the first decision and stay
    apart, and both still hit."""
    env, scn = _crossing_45()
    from glider_torchrl.env import shield_switch_gains

    env.cfg.shield_switch_m = 800.0
    law = RangeExcessGuidance(env.cfg, env.layout, **shield_switch_gains(env.cfg))
    law.debug = {}
    obs = env.load_scenario(scn)["agents", "observation"]
    law.shield(obs, torch.zeros(1, 2))
    assert law.debug["switch"].all()
    dc = RangeExcessGuidance(env.cfg, env.layout, dc_m=800.0)
    dc.debug = {}
    dc._deconflict(dc._state(obs), obs, torch.zeros(1, 2))
    assert not dc.debug["deconflict"].any()  # 40 s ahead: beyond its 20 s
    plain = RangeExcessGuidance(env.cfg, env.layout, avoid_m=0.0, escape_m=0.0, sep_m=0.0)
    straight = _fly(env, scn, lambda obs: plain(obs).squeeze(-1), env.max_steps)
    flown = _fly(env, scn, _switched_law(env, law), env.max_steps)
    assert float(straight["min_separation_km"].min()) < 0.5 < float(flown["min_separation_km"].min())
    assert float(flown["distance_km"].max()) < 5.0


@pytest.mark.parametrize("latch", [False, True])
def test_planner_switch_latch_keeps_the_planner_to_t_f(latch):
    """_crossing_45 in the env, its shield's switch over the law without avoidance (which flies it straight).
    The switch flies both aircraft at the first decision. Without env.shield_switch_latch it hands them
    back once that law's plan is clear; with it, the planner flies every later decision. Both keep the
    pair apart and hit."""
    env, scn = _crossing_45(shield=True, shield_fence_m=0.0, shield_switch_m=800.0, shield_switch_latch=latch)
    plain = RangeExcessGuidance(env.cfg, env.layout, avoid_m=0.0, escape_m=0.0, sep_m=0.0)
    td = env.load_scenario(scn)
    flown, ever = [], []
    with torch.no_grad():
        for _ in range(env.max_steps):
            td["agents", "action"] = plain(td["agents", "observation"])
            ever.append(env.switched.clone())  # before the step: the last one resets the finished cluster
            nxt, td = env.step_and_maybe_reset(td)
            flown.append(env._shield.switched.clone())
    flown = torch.stack(flown)  # [decisions, 1, 2]
    assert flown[0].all() and not ever[0].any() and ever[-1].all()
    assert bool(flown.all()) == latch
    info = nxt["next", "agents", "info"]
    assert float(info["min_separation_km"].min()) > 0.5
    assert float(info["distance_km"].max()) < 5.0


def test_planner_switch_leaves_clear_traffic_alone():
    """The same crossing with aircraft 1 4 km behind (its closest approach, flown straight, is over
    2 km): the switch changes no action at any decision."""
    env, scn = _crossing_45(lag_m=4000.0)
    from glider_torchrl.env import shield_switch_gains

    env.cfg.shield_switch_m = 800.0
    law = RangeExcessGuidance(env.cfg, env.layout, **shield_switch_gains(env.cfg))
    law.debug = {}
    straight = _fly(env, scn, lambda obs: torch.zeros(obs.shape[:-1]), env.max_steps)
    assert float(straight["min_separation_km"].min()) > 2.0
    td = env.load_scenario(scn)
    a = torch.zeros(1, 2)
    with torch.no_grad():
        for _ in range(env.max_steps):
            obs = td["agents", "observation"]
            torch.testing.assert_close(law.shield(obs, a), a)
            assert not law.debug["switch"].any()
            td["agents", "action"] = a.unsqueeze(-1)
            _, td = env.step_and_maybe_reset(td)


def test_compiled_switch_predictor_equals_eager():
    """RangeExcessGuidance.compile() (env.shield_compile) fuses the predictor's per-decision step with
    torch.compile: over random actions in a crowded cluster, where the switch overrides many aircraft
    (both stages run), it gives the same shielded actions as the eager predictor, and it really ran
    compiled (no fallback)."""
    from glider_torchrl.env import shield_switch_gains

    env = GliderClusterEnv({"agents": 8, "clusters": 3, "neighbors": 3, "neighbor_intent": True,
                            "shield_switch_m": 800.0}, {"mode": "gusty", "max": 30}, seed=3)
    eager = RangeExcessGuidance(env.cfg, env.layout, **shield_switch_gains(env.cfg))
    fused = RangeExcessGuidance(env.cfg, env.layout, **shield_switch_gains(env.cfg)).compile()
    eager.debug, g = {}, torch.Generator().manual_seed(4)
    td = env.reset()
    switched = 0
    with torch.no_grad():
        for _ in range(6):
            obs = td["agents", "observation"]
            a = torch.rand(3, 8, generator=g) * 2 - 1
            out = eager.shield(obs, a)
            switched += int(eager.debug["switch"].sum())
            torch.testing.assert_close(fused.shield(obs, a), out, rtol=0, atol=1e-5)
            td["agents", "action"] = a.unsqueeze(-1)
            _, td = env.step_and_maybe_reset(td)
    assert switched > 0 and fused.compiled


def test_compiled_predictor_falls_back_to_eager_with_a_warning(monkeypatch):
    """Where torch.compile fails (no C++ compiler, an unsupported op), the predictor warns and goes on
    eager: the same actions as a law that was never compiled."""
    from glider_torchrl.env import shield_switch_gains

    def broken(fn, **kw):
        def run(*args):
            raise RuntimeError("no C++ compiler")
        return run

    env, scn = _crossing_45()
    env.cfg.shield_switch_m = 800.0
    obs = env.load_scenario(scn)["agents", "observation"]
    eager = RangeExcessGuidance(env.cfg, env.layout, **shield_switch_gains(env.cfg))
    monkeypatch.setattr(torch, "compile", broken)
    law = RangeExcessGuidance(env.cfg, env.layout, **shield_switch_gains(env.cfg)).compile()
    with pytest.warns(RuntimeWarning, match="compiled predictor failed"):
        out = law.shield(obs, torch.zeros(1, 2))
    assert not law.compiled
    torch.testing.assert_close(out, eager.shield(obs, torch.zeros(1, 2)))
    assert not torch.equal(out, torch.zeros(1, 2))  # the crossing is switched: the predictor ran
