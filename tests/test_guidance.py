"""The classical guidance (glider_torchrl.guidance): the range-excess law, its planner and its reflexes."""

from dataclasses import replace

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import TransformedEnv

from glider_torchrl.env import GliderClusterEnv
from glider_torchrl.env.decoded import decode
from glider_torchrl.guidance import ClassicalPolicy, PlannerGains, ReflexGains, baseline_policy
from glider_torchrl.guidance.gains import OFF
from glider_torchrl.keys import ACTION, DATALINK, LINK, OBS, OWN
from glider_torchrl.sim.dynamics import arc_half_angle


def _act(policy, obs, datalink=None):
    return policy.act(obs, datalink).unsqueeze(-1)


def _final_info(env, policy):
    with torch.no_grad():
        td = env.rollout(env.max_steps, policy)
    assert td.batch_size[-1] == env.max_steps
    return td["next", "agents", "info"][:, -1]


class Constant(torch.nn.Module):
    """A policy that always commands `value` (and may blind the wind cue of another policy)."""

    def __init__(self, value=0.0):
        super().__init__()
        self.value = value

    def forward(self, td):
        obs = td.get(OBS)
        td.set(ACTION, torch.full((*obs.shape[:-1], 1), self.value))
        return td


def test_arc_half_angle_inverts_theta_over_sin():
    theta = torch.linspace(1e-3, 3.0, 200)
    q = theta / torch.sin(theta)
    assert torch.allclose(arc_half_angle(q), theta, atol=2e-4)
    assert torch.all(arc_half_angle(torch.tensor([0.5, 1.0])) == 0)


def test_shape_and_leading_dims():
    env = GliderClusterEnv({"agents": 5, "clusters": 3}, {"max": 30}, seed=0)
    policy = baseline_policy(env)
    obs = env.reset()[OBS]
    a = _act(policy, obs)
    assert a.shape == (3, 5, 1) and torch.isfinite(a).all()
    # each cluster is decided on its own rows: one cluster alone gets the actions it gets in the batch
    torch.testing.assert_close(_act(policy, obs[1:2]), a[1:2], atol=1e-5, rtol=1e-5)
    stacked = torch.stack([obs, obs])  # any leading dims: [2, B, N, obs_dim]
    torch.testing.assert_close(_act(policy, stacked)[1], a, atol=1e-5, rtol=1e-5)  # reduction order may differ
    with pytest.raises(ValueError, match="features"):
        policy.act(obs[..., :-1])
    with pytest.raises(ValueError, match="turn_step_deg"):
        PlannerGains(turn_step_deg=0.0).validate()
    with pytest.raises(ValueError, match="datalink"):
        ClassicalPolicy(env.layout, PlannerGains(intent=True))


def test_action_of_an_aircraft_depends_only_on_its_own_row():
    env = GliderClusterEnv({"agents": 6, "clusters": 4}, {"max": 30}, seed=1)
    policy = baseline_policy(env)
    td = env.reset()
    for _ in range(5):  # a state with non-zero yaw rates and neighbours nearby
        td = env.step(policy(td))["next"]
    obs = td[OBS]
    a = policy.act(obs)
    gen = torch.Generator().manual_seed(0)
    for j in range(env.n_agents):
        other = obs.clone()
        other[:, j] = other[:, j] + 0.3 * torch.randn(other[:, j].shape, generator=gen)
        b = policy.act(other)
        keep = torch.ones(env.n_agents, dtype=torch.bool)
        keep[j] = False
        assert torch.equal(b[:, keep], a[:, keep])
        assert not torch.equal(b[:, j], a[:, j])


def test_rollout_hits_targets_where_doing_nothing_fails():
    cfg = ({"agents": 4, "clusters": 8}, {"mode": "none"})
    env = GliderClusterEnv(*cfg, seed=0)
    info = _final_info(env, baseline_policy(env))
    miss = info["distance_km"]
    assert miss.median() < 0.1 and miss.mean() < 2.0
    assert (info["out_of_area"] == 0).all()
    idle = GliderClusterEnv(*cfg, seed=0)  # same scenarios, action 0
    idle_miss = _final_info(idle, Constant(0.0))["distance_km"]
    assert idle_miss.mean() > 20.0 and idle_miss.median() > 10 * miss.median() + 5.0


def test_wind_cue_improves_accuracy_in_constant_wind():
    cfg = ({"agents": 4, "clusters": 8}, {"mode": "constant", "max": 30})
    env = GliderClusterEnv(*cfg, seed=1)
    with_cue = _final_info(env, baseline_policy(env))["distance_km"]
    blind_env = GliderClusterEnv(*cfg, seed=1)  # same scenarios and winds
    law = baseline_policy(blind_env)
    cue = blind_env.layout.slices["wind_cue"]

    class Blind(torch.nn.Module):
        def forward(self, td):
            o = td.get(OBS).clone()
            o[..., cue] = 0.0
            td.set(ACTION, law.act(o).unsqueeze(-1))
            return td

    without = _final_info(blind_env, Blind())["distance_km"]
    assert with_cue.median() < 0.1
    assert without.median() > with_cue.median() + 0.1
    assert without.mean() > with_cue.mean()


def test_layouts_without_wind_cue_or_neighbours():
    env = GliderClusterEnv({"agents": 1, "clusters": 2, "neighbors": 0, "wind_cue": False}, {"max": 30}, seed=2)
    a = baseline_policy(env).act(env.reset()[OBS])
    assert a.shape == (2, 1) and torch.isfinite(a).all()


def _head_on():
    """Two aircraft 12 km apart nose to nose with a 300 m lateral offset, in still air."""
    env = GliderClusterEnv({"agents": 2, "clusters": 1, "neighbors": 1}, {"mode": "none"}, seed=0)
    scn = env.sample_scenario()
    scn.update(
        x0=torch.tensor([[30000.0, 42000.0]]),
        y0=torch.tensor([[40000.0, 40300.0]]),
        phi0=torch.tensor([[0.0, torch.pi]]),
        xf=torch.tensor([[90000.0, 5000.0]]),
        yf=torch.tensor([[40000.0, 40300.0]]),
    )
    return env, scn


def test_separation_layer_resolves_a_head_on_conflict():
    """The head-on pair, both flying straight, passes through the 500 m radius after about 9 s. The
    separation layer on top of that straight "plan" turns both to the right (rules of the air) and they
    pass clear; straight on, they do not."""
    env, scn = _head_on()
    from glider_torchrl.guidance import Reflexes

    layer = Reflexes(env.cfg, ReflexGains(escape_m=0.0, sep_m=800.0))

    def separated(obs):
        st, nb = env.layout.own_state(obs), {**env.layout.tracks(obs), "gv": env.layout.ground_velocity(obs)}
        return layer(st, nb, torch.zeros(obs.shape[:-1]))

    first = separated(env.load_scenario(scn)[OBS])
    assert torch.all(first < 0)  # both see it and both turn right
    seps = {}
    for name, fn in (("straight", lambda o: torch.zeros(o.shape[:-1])), ("separated", separated)):
        td = env.load_scenario(scn)
        with torch.no_grad():
            for _ in range(10):  # 20 s: past the crossing
                td[ACTION] = fn(td[OBS]).unsqueeze(-1)
                nxt, td = env.step_and_maybe_reset(td)
        seps[name] = float(nxt["next", "agents", "info", "min_separation_km"].min())
    assert seps["straight"] < 0.5 < seps["separated"]


def test_planner_with_intent_reads_the_datalink_and_keeps_a_crossing_apart():
    """Two aircraft whose straight paths to their targets cross at the same time 40 s ahead. The planner
    with intent (neighbours flown on the law to their own targets, from the datalink) flies both clear
    and both hit; without avoidance the pair passes through the 500 m radius."""
    import math

    c45 = math.cos(math.pi / 4)
    x1, y1 = 50000.0 - 27200.0 * c45, 40000.0 - 27200.0 * c45
    env = TransformedEnv(
        GliderClusterEnv({"agents": 2, "clusters": 1, "neighbors": 1}, {"mode": "none"}, seed=0, datalink=True)
    )
    base = env.base_env
    scn = base.sample_scenario()
    t = lambda v: torch.tensor([v])  # noqa: E731
    scn.update(
        x0=t([22800.0, x1]),
        y0=t([40000.0, y1]),
        phi0=t([0.0, math.pi / 4]),
        xf=t([90800.0, x1 + 68000.0 * c45]),
        yf=t([40000.0, y1 + 68000.0 * c45]),
    )
    results = {}
    for name, planner in (
        ("none", PlannerGains(avoid_m=0.0)),
        ("intent", PlannerGains(avoid_m=1000.0, avoid_horizon_s=100.0, intent=True, sense=True)),
    ):
        policy = ClassicalPolicy(base.layout, planner, OFF, datalink=base.datalink)
        td = base.load_scenario(scn)
        with torch.no_grad():
            for _ in range(base.max_steps):
                nxt, td = base.step_and_maybe_reset(policy(td))
        results[name] = nxt["next", "agents", "info"]
    assert float(results["none"]["min_separation_km"].min()) < 0.5
    assert float(results["intent"]["min_separation_km"].min()) > 0.5
    assert float(results["intent"]["distance_km"].max()) < 5.0


def test_the_baseline_policy_is_a_tensordict_module_with_its_keys():
    env = GliderClusterEnv({"agents": 3, "clusters": 2, "neighbors": 2}, {"mode": "none"}, seed=0, datalink=True)
    law = baseline_policy(env)
    assert law.in_keys == [OBS] and law.out_keys == [ACTION]
    planner = ClassicalPolicy(env.layout, PlannerGains(intent=True), datalink=env.datalink)
    assert ("agents", "datalink") in planner.in_keys
    td = env.reset()
    out = planner(TensorDict({"agents": td["agents"].select("observation", "datalink")}, [2]))
    assert out[ACTION].shape == (2, 3, 1)


def test_named_baselines_and_their_inputs():
    """policy=baseline's names: "planner" reads the datalink (intent), "law" the observation alone, "dense" is the
    planner for dense clusters; a wrong
    name is refused naming the field and the allowed names."""
    from glider_torchrl.guidance.policy import BASELINES

    env = GliderClusterEnv({"agents": 3, "clusters": 2, "neighbors": 2}, {"mode": "none"}, seed=0, datalink=True)
    from glider_torchrl.guidance.gains import BASELINE_NAMES

    assert set(BASELINES) == set(BASELINE_NAMES)  # the names the configs accept are the baselines there are
    planner, law = baseline_policy(env, "planner"), baseline_policy(env, "law")
    assert ("agents", "datalink") in planner.in_keys and law.in_keys == [OBS]
    # "dense": the planner's plans with faded conflicts and a softer pass sense, the separation layer at 0.6 km as
    # its only reflex
    dense = baseline_policy(env, "dense")
    assert dense.planner.g == replace(planner.planner.g, avoid_fade_mps=10.0, sense_penalty=1.0)
    assert ("agents", "datalink") in dense.in_keys
    assert (dense.reflexes.g.escape_m, dense.reflexes.g.sep_m) == (0.0, 600.0)
    assert (planner.reflexes.g.escape_m, planner.reflexes.g.sep_m) == (600.0, 800.0)
    assert BASELINES["planner"].intent and BASELINES["planner"].sense and BASELINES["planner"].avoid_m == 1000.0
    with pytest.raises(ValueError, match="baseline='nope' is invalid: allowed range is one of"):
        baseline_policy(env, "nope")
    with pytest.raises(ValueError, match="datalink"):
        baseline_policy(GliderClusterEnv({"agents": 3, "clusters": 2, "neighbors": 2}, seed=0), "planner")


def _crossing(lag_m=0.0):
    """Two aircraft on straight tracks that cross at 45 deg 40 s ahead (27.2 km each at 680 m/s; aircraft 1
    `lag_m` further back), each to a target straight ahead at exactly its path length: the law flies both straight."""
    import math

    c45 = math.cos(math.pi / 4)
    env = GliderClusterEnv({"agents": 2, "clusters": 1, "neighbors": 1}, {"mode": "none"}, seed=0, datalink=True)
    x1, y1 = 50000.0 - (27200.0 + lag_m) * c45, 40000.0 - (27200.0 + lag_m) * c45
    scn = env.sample_scenario()
    t = lambda v: torch.tensor([v])  # noqa: E731
    scn.update(
        x0=t([22800.0, x1]),
        y0=t([40000.0, y1]),
        phi0=t([0.0, math.pi / 4]),
        xf=t([90800.0, x1 + 68000.0 * c45]),
        yf=t([40000.0, y1 + 68000.0 * c45]),
    )
    td = env.load_scenario(scn)
    dec = decode(env.layout, env.datalink, td[OBS], td[DATALINK])
    return env, dec[OWN], dec[LINK]


def test_conflict_map_sees_a_crossing_on_the_straight_plan_and_a_way_out():
    """The 45 deg crossing 40 s ahead: the straight-on plan of both aircraft is in conflict, some other
    turn-on is clear; with aircraft 1 4 km behind, the straight-on plans are clear (and most others: only
    hard turns toward the other aircraft meet it). As a transform it writes
    ("agents", "conflict_map") after the reset and every step."""
    from glider_torchrl.guidance.conflict_map import ConflictMap

    gains = PlannerGains(avoid_m=1000.0, avoid_horizon_s=100.0, intent=True, sense=True)
    for lag, conflict in ((0.0, True), (4000.0, False)):
        base, st, nb = _crossing(lag)
        cmap = ConflictMap(base.layout, base.datalink, gains)
        both = cmap.conflict_map(st, nb)[0]  # [2 aircraft, 2 plans]
        assert both.shape == (2, 2 * cmap.plans) and cmap.width == 2 * cmap.plans
        m, regret = both[:, : cmap.plans], both[:, cmap.plans :]  # the depths, then the regrets
        assert bool((m <= 3).all())  # within three radii on the wrong side at the deepest
        assert bool((regret > 0).any(-1).all())
        # the cheapest plan (regret 0) is one the planner would fly: clear of the other aircraft where any is
        cheapest = regret.argmin(-1, keepdim=True)
        assert bool((m.gather(-1, cheapest) == 0).all())
        straight = int(cmap.planner.deltas.abs().argmin())
        if conflict:
            assert bool((m[:, straight] > 0).all()) and bool((m == 0).any(-1).all())
        else:
            assert bool((m[:, straight] == 0).all()) and bool((m > 0).float().mean() < 0.5)
    env = TransformedEnv(
        GliderClusterEnv({"agents": 3, "clusters": 2, "neighbors": 2}, seed=0, datalink=True),
        ConflictMap(base.layout, base.datalink, gains),
    )
    out = env.rollout(2, lambda td: td.set(ACTION, torch.zeros(2, 3, 1)))
    assert out["agents", "conflict_map"].shape == (2, 2, 3, 70)
    assert out["next", "agents", "conflict_map"].shape == (2, 2, 3, 70)


def test_a_fading_conflict_counts_as_a_pass_wider_by_the_fade_times_its_time_ahead():
    """The straight plans of the 45 deg crossing meet 40 s ahead (closing at 2 v sin 22.5 deg = 520 m/s, so the
    least of distance + fade * t stays at t = 40 s for any fade below that): with avoid_fade_mps = f the straight
    plan's depth drops by 40 f / avoid_m, and a fade that widens the pass beyond avoid_m frees it."""
    from glider_torchrl.guidance import Planner

    env, st, nb = _crossing()
    base = PlannerGains(avoid_m=1000.0, avoid_horizon_s=100.0, intent=True)
    depth = {}
    for f in (0.0, 10.0, 30.0):
        planner = Planner(env.cfg, replace(base, avoid_fade_mps=f))
        d = planner.turn_ons(st["x"]).expand(*st["x"].shape, -1)
        depth[f] = planner.evaluate(st, nb, d)[3][0, :, planner.straight]  # both aircraft
    assert bool((depth[0.0] > 0.9).all())  # the tracks meet: a pass within 0.1 km
    assert torch.allclose(depth[0.0] - depth[10.0], torch.full((2,), 0.4), atol=0.02)
    assert bool((depth[30.0] == 0).all())  # 40 s * 30 m/s = 1.2 km: wider than avoid_m


def test_a_pass_on_the_other_side_counts_nearer_by_the_sense_penalty():
    """With the pass sense, a plan that passes the other aircraft on the other side than the straight plan
    does counts as a pass sense_penalty * avoid_m nearer than it is: its depth rises by exactly that penalty
    (the pass itself is the same plan, the same prediction)."""
    from glider_torchrl.guidance import Planner

    env, st, nb = _crossing()
    base = PlannerGains(avoid_m=1000.0, avoid_horizon_s=100.0, intent=True, sense=True)
    close = {}
    for p in (2.0, 1.0):
        planner = Planner(env.cfg, replace(base, sense_penalty=p))
        d = planner.turn_ons(st["x"]).expand(*st["x"].shape, -1)
        close[p] = planner.evaluate(st, nb, d, nominal_plan=planner.straight)[3][0, 0]
    plain = Planner(env.cfg, replace(base, sense=False))
    d = plain.turn_ons(st["x"]).expand(*st["x"].shape, -1)
    free = plain.evaluate(st, nb, d)[3][0, 0]
    flipped = close[2.0] != free  # the plans that pass on the other side (and within 3 avoid_m)
    assert bool(flipped.any()) and bool((~flipped).any())
    # depth = (R - d_eff) / R: a pass within R counted 2 R nearer is 2 deeper than itself, 1 R nearer 1 deeper
    near = flipped & (free > 0)
    assert bool(near.any())
    assert torch.allclose(close[2.0][near], free[near] + 2.0, atol=1e-5)
    assert torch.allclose(close[1.0][near], free[near] + 1.0, atol=1e-5)
    assert torch.equal(close[1.0][~flipped], close[2.0][~flipped])
