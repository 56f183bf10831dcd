"""The onboard layers (glider_torchrl.onboard) as TorchRL transforms around the env."""

import math

import pytest
import torch
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import check_env_specs

from glider_torchrl.env import GliderClusterEnv
from glider_torchrl.env.decoded import Decode
from glider_torchrl.guidance import ClassicalPolicy, PlannerGains
from glider_torchrl.guidance.gains import OFF
from glider_torchrl.keys import ACTION, OBS, SEPARATED
from glider_torchrl.onboard import (
    Barrier,
    Geofence,
    OnboardConfig,
    OverrideCost,
    PlannerSwitch,
    Separation,
    flight_stack,
    training_stack,
)

ONBOARD = OnboardConfig(compile=False)


def _pair_scenario(env, x0, y0, phi0, xf, yf):
    scn = env.sample_scenario()
    t = lambda v: torch.tensor([v], dtype=torch.float32)  # noqa: E731
    scn.update(x0=t(x0), y0=t(y0), phi0=t(phi0), xf=t(xf), yf=t(yf))
    return scn


def _fly(env: TransformedEnv, scn, command, steps):
    """Fly `command(td) -> [B, N]` for `steps` decisions from `scn`; the step outputs, stacked."""
    td = env.reset()  # the layers' keys, False
    td.update(env.base_env.load_scenario(scn))
    out = []
    with torch.no_grad():
        for _ in range(steps):
            td[ACTION] = command(td).unsqueeze(-1)
            nxt, td = env.step_and_maybe_reset(td)
            out.append(nxt)
    return torch.stack(out, 1)


def _edge_env(stack, onboard=ONBOARD, **reward):
    base = GliderClusterEnv({"agents": 1, "clusters": 1, "neighbors": 0}, {"mode": "none"}, reward, seed=0)
    scn = _pair_scenario(base, [85000.0], [37500.0], [0.0], [60000.0], [37500.0])  # 20 km from the east edge
    return stack(base, onboard), scn


@pytest.mark.parametrize("shield", [False, True])
def test_geofence_turns_back_before_the_edge(shield):
    """One aircraft 20 km from the east edge flying straight at it: with zero commands it leaves the task
    space within 30 s; with the geofence it is turned back and stays inside."""
    env, scn = _edge_env(training_stack, OnboardConfig(layers=shield, compile=False))
    rollout = _fly(env, scn, lambda td: torch.zeros(1, 1), 25)
    out = rollout["next", "agents", "info", "out_of_area"][:, -1]
    assert float(out.max()) == (0.0 if shield else 1.0)


def test_the_rollout_keeps_the_policy_action_and_the_env_flies_the_rewritten_one():
    """TorchRL keeps the policy's action in the rollout (what the buffer learns on), while the geofence's
    override is what the aircraft flew: its flag is set on the steps where the two differ, and the flown
    action is the one the env records as the previous action of the next observation."""
    env, scn = _edge_env(training_stack)
    rollout = _fly(env, scn, lambda td: torch.zeros(1, 1), 25)
    policy_a = rollout[ACTION].squeeze(-1)
    flag = rollout["next", "agents", "geofence_override"].squeeze(-1)
    flown = rollout["next", "agents", "observation"][..., env.base_env.layout.slices["previous_action"]].squeeze(-1)
    assert torch.equal(policy_a, torch.zeros_like(policy_a))
    assert bool(flag.any()) and not bool(flag.all())
    assert torch.equal(flag, (flown - policy_a).abs() > 1e-6)


def test_override_cost_is_paid_on_the_overridden_steps_only():
    """reward.w_override: r_override is -w_override exactly where the geofence changed the action, and the
    reward is the env's own reward plus it."""
    env, scn = _edge_env(training_stack, w_override=1.5)
    rollout = _fly(env, scn, lambda td: torch.zeros(1, 1), 25)
    flag = rollout["next", "agents", "geofence_override"]
    paid = rollout["next", "agents", "info", "r_override"]
    torch.testing.assert_close(paid, torch.where(flag, -1.5, 0.0))
    bare, _ = _edge_env(lambda b, o: TransformedEnv(b), w_override=1.5)
    # the bare env flies the policy's 0 and so drifts off: compare the reward on the first step, before any override
    assert not bool(flag[:, 0].any())
    first = _fly(bare, scn, lambda td: torch.zeros(1, 1), 1)
    torch.testing.assert_close(rollout["next", "agents", "reward"][:, 0], first["next", "agents", "reward"][:, 0])


def test_geofence_leaves_a_safe_action_alone_and_looks_no_further_than_t_f():
    base = GliderClusterEnv({"agents": 1, "clusters": 1, "neighbors": 0}, {"mode": "none"}, seed=0)
    fence = Geofence(base.layout, 1000.0, 40.0)
    scn = _pair_scenario(base, [50000.0], [37500.0], [0.0], [90000.0], [37500.0])
    obs = base.load_scenario(scn)[OBS]
    a = torch.tensor([[0.37]])
    assert torch.equal(fence.fence(base.layout.own_state(obs), a), a)  # 55 km from the east edge
    # 8 km from the east edge, flying at it: a full-rate turn cannot keep 1 km; with 10 s left the flight
    # ends 1.2 km inside, nothing to protect
    scn = _pair_scenario(base, [97000.0], [37500.0], [0.0], [90000.0], [37500.0])
    obs = base.load_scenario(scn)[OBS].clone()
    for t_go, acts in ((100.0, True), (15.0, True), (10.0, False)):
        obs[..., base.layout.slices["time_to_go"]] = t_go / base.cfg.t_f
        out = fence.fence(base.layout.own_state(obs), torch.zeros(1, 1))
        assert bool((out.abs() > 0).all()) == acts, t_go


@pytest.mark.parametrize("action", [0.4, -1.0])
def test_geofence_prediction_matches_the_env_flying_the_same_commands(action):
    """The geofence's decision against the env itself: it overrides exactly when the better of its two
    recoveries (the action for one decision, then full left or right), flown by the env in still air for
    60 s, comes within the margin. The margin is set between the two options' flown minima, so the
    prediction must get their order and size right within 30 m."""
    base = GliderClusterEnv({"agents": 1, "clusters": 1, "neighbors": 0}, {"mode": "none"}, seed=0)
    scn = _pair_scenario(base, [60000.0], [20000.0], [-1.2], [90000.0], [37500.0])
    flown = []
    for commands in ([action] + [1.0] * 29, [action] + [-1.0] * 29):
        td = base.load_scenario(scn)
        gaps = []
        with torch.no_grad():
            for u in commands:
                td[ACTION] = torch.tensor([[[u]]])
                _, td = base.step_and_maybe_reset(td)
                gaps.append(min(float(base.x), 105000.0 - float(base.x), float(base.y), 75000.0 - float(base.y)))
        flown.append(min(gaps))
    best = max(flown)
    obs = base.load_scenario(scn)[OBS]
    st = base.layout.own_state(obs)
    for margin, acts in ((best + 60.0, True), (best - 60.0, False)):
        out = Geofence(base.layout, margin, 60.0).fence(st, torch.tensor([[action]]))
        assert bool((out - action).abs().item() > 1e-6) == acts, (margin, flown)


def _crossing_45(lag_m=0.0):
    """Aircraft 0 flies east, aircraft 1 north-east (45 deg), each with its target exactly 68 km (v t_f)
    straight ahead (no range excess): flown straight they reach the crossing point (50, 40) km together
    after 40 s, or aircraft 1 `lag_m` behind."""
    c45 = math.cos(math.pi / 4)
    x1, y1 = 50000.0 - (27200.0 + lag_m) * c45, 40000.0 - (27200.0 + lag_m) * c45
    base = GliderClusterEnv({"agents": 2, "clusters": 1, "neighbors": 1}, {"mode": "none"}, seed=0, datalink=True)
    scn = _pair_scenario(
        base,
        [22800.0, x1],
        [40000.0, y1],
        [0.0, math.pi / 4],
        [90800.0, x1 + 68000.0 * c45],
        [40000.0, y1 + 68000.0 * c45],
    )
    return base, scn


def _straight_law(base):
    """The classical law without any avoidance of its own: it flies _crossing_45 straight."""
    law = ClassicalPolicy(base.layout, PlannerGains(avoid_m=0.0), OFF)
    return lambda td: law.act(td[OBS])


def test_planner_switch_resolves_a_crossing_40_s_ahead_and_latches_to_t_f():
    """Flown by the law without avoidance the pair passes through the 500 m radius. Under the flight stack's
    planner switch both aircraft are switched before the crossing, once flying straight on loses separation
    the planner would keep; latched from then on (the switch flies every later decision to t_f), they stay
    apart and hit; the latch is a state key of the rollout, False after a reset."""
    base, scn = _crossing_45()
    straight = _fly(TransformedEnv(base), scn, _straight_law(base), base.max_steps)
    assert float(straight["next", "agents", "info", "min_separation_km"].min()) < 0.5
    base, scn = _crossing_45()
    onboard = OnboardConfig(fence_m=0.0, switch_m=800.0, compile=False)
    env = flight_stack(base, onboard)
    flown = _fly(env, scn, _straight_law(base), base.max_steps)
    active = flown["next", "agents", "switch_active"].squeeze(-1)[0]  # [T, 2]
    latch = flown["next", "agents", "switched"].squeeze(-1)[0]
    first = active.float().argmax(0)  # each aircraft's first switched decision
    assert bool(active.any(0).all()) and bool((first * base.cfg.dt < 40.0).all())  # before the crossing at 40 s
    for i in range(2):  # from its first switched decision on, the switch flies every decision: latched
        assert (
            bool(active[first[i] :, i].all())
            and bool(latch[first[i] :, i].all())
            and not bool(latch[: first[i], i].any())
        )
    assert not bool(flown["agents", "switched"][:, 0].any())  # before the first decision
    info = flown["next", "agents", "info"]
    assert float(info["min_separation_km"].min()) > 0.5 and float(info["distance_km"][:, -1].max()) < 5.0
    assert not bool(env.reset()["agents", "switched"].any())


def test_planner_switch_leaves_clear_traffic_alone():
    """The same crossing with aircraft 1 4 km behind (closest approach over 2 km): the switch changes no
    action at any decision."""
    base, scn = _crossing_45(lag_m=4000.0)
    env = flight_stack(base, OnboardConfig(fence_m=0.0, switch_m=800.0, compile=False))
    flown = _fly(env, scn, lambda td: torch.zeros(1, 2), base.max_steps)
    assert float(flown["next", "agents", "info", "min_separation_km"].min()) > 2.0
    assert not bool(flown["next", "agents", "switch_active"].any())


def test_separation_layer_turns_the_crossing_pair_apart_within_its_horizon_only():
    """The 45 deg crossing flown straight passes through the 500 m radius at 40 s. Under the separation layer alone
    (no switch, no geofence), nothing changes before the pair's straight-line closest approach is 10 s ahead (30 s
    in); from then both aircraft turn and the pair keeps 500 m. Clear traffic (4 km behind) is never touched."""
    base, scn = _crossing_45()
    flown = _fly(TransformedEnv(base, Separation(base.layout, 600.0, 10.0)), scn, _straight_law(base), base.max_steps)
    sep = flown["next"][SEPARATED].squeeze(-1)[0]  # [T, 2]
    first = sep.float().argmax(0) * base.cfg.dt  # s, each aircraft's first override
    assert bool(sep.any(0).all()) and bool((first >= 28.0).all()) and bool((first < 40.0).all())
    assert float(flown["next", "agents", "info", "min_separation_km"].min()) > 0.5
    base, scn = _crossing_45(lag_m=4000.0)
    clear = _fly(TransformedEnv(base, Separation(base.layout, 600.0, 10.0)), scn, _straight_law(base), base.max_steps)
    assert not bool(clear["next"][SEPARATED].any())


def test_the_flight_stack_flies_the_barrier_above_the_density_threshold_and_the_reflex_layer_below():
    """onboard.separation=auto: the crossing pair (0.25 aircraft per 1000 km^2) flies the reflex layer at the default
    threshold and the barrier filter with the threshold below its density; each, alone on the straight law (the
    switch at 1 m does nothing), turns both aircraft and keeps the pair 0.5 km apart."""
    for dense, kind in ((OnboardConfig.dense_per_1000km2, Separation), (0.1, Barrier)):
        base, scn = _crossing_45()
        env = flight_stack(base, OnboardConfig(fence_m=0.0, switch_m=1.0, compile=False, dense_per_1000km2=dense))
        assert [type(t) for t in env.transform][1] is kind
        flown = _fly(env, scn, _straight_law(base), base.max_steps)
        sep = flown["next"][SEPARATED].squeeze(-1)[0]  # [T, 2]
        assert bool(sep.any(0).all()) and not bool(flown["next", "agents", "switch_active"].any())
        assert float(flown["next", "agents", "info", "min_separation_km"].min()) > 0.5
    assert base.cfg.density < OnboardConfig.dense_per_1000km2


def _crowded_env() -> GliderClusterEnv:
    """3 clusters of 8 aircraft in gusty wind, with the datalink: the switch has work to do."""
    return GliderClusterEnv(
        {"agents": 8, "clusters": 3, "neighbors": 3}, {"mode": "gusty", "max": 30}, seed=3, datalink=True
    )


def _random_decisions(base, decisions: int, seed: int, full_rate: bool, before=None):
    """Yields each decision's state of `base` flown on random actions (full-rate turns or uniform), latch
    cleared and `before(td)` applied, with its action set."""
    g = torch.Generator().manual_seed(seed)
    td = base.reset()
    for _ in range(decisions):
        td.set(("agents", "switched"), torch.zeros(3, 8, 1, dtype=torch.bool))
        if before is not None:
            td = before(td)
        u = torch.rand(3, 8, generator=g) * 2 - 1
        td[ACTION] = (torch.sign(u) if full_rate else u).unsqueeze(-1)
        yield td
        _, td = base.step_and_maybe_reset(td)


@pytest.mark.slow
def test_compiled_switch_predictor_equals_eager():
    """PlannerSwitch(compile=True) fuses the predictor's per-decision step with torch.compile: over random
    actions in a crowded cluster, where the switch flies many aircraft, the same actions as eager."""
    base = _crowded_env()
    eager = PlannerSwitch(base.layout, base.datalink, 800.0, 100.0)
    fused = PlannerSwitch(base.layout, base.datalink, 800.0, 100.0, compile=True)
    switched = 0
    with torch.no_grad():
        for td in _random_decisions(base, 6, seed=4, full_rate=False):
            out = eager(td.clone())
            switched += int(out["agents", "switch_active"].sum())
            torch.testing.assert_close(fused(td.clone())[ACTION], out[ACTION], rtol=0, atol=1e-5)
    assert switched > 0 and fused.planner.compiled


def test_compiled_predictor_falls_back_to_eager_with_a_warning(monkeypatch):
    def broken(fn, **kw):
        def run(*args):
            raise RuntimeError("no C++ compiler")

        return run

    base, scn = _crossing_45()
    td = base.load_scenario(scn)
    td.set(("agents", "switched"), torch.zeros(1, 2, 1, dtype=torch.bool))
    td[ACTION] = torch.zeros(1, 2, 1)
    eager = PlannerSwitch(base.layout, base.datalink, 800.0, 100.0)(td.clone())[ACTION]
    monkeypatch.setattr(torch, "compile", broken)
    layer = PlannerSwitch(base.layout, base.datalink, 800.0, 100.0, compile=True)
    with pytest.warns(RuntimeWarning, match="compiled predictor failed"):
        out = layer(td.clone())[ACTION]
    assert not layer.planner.compiled  # the warning says the compiled predictor ran, failed, and eager took over
    torch.testing.assert_close(out, eager)


def test_stacks_have_valid_specs_and_bad_layers_say_why():
    base = GliderClusterEnv({"agents": 3, "clusters": 2, "neighbors": 2}, seed=0, datalink=True)
    check_env_specs(flight_stack(base, ONBOARD))
    check_env_specs(training_stack(GliderClusterEnv({"agents": 3, "clusters": 2, "neighbors": 2}, seed=0), ONBOARD))
    assert len(flight_stack(base, OnboardConfig(layers=False)).transform) == 0
    assert [type(t) for t in flight_stack(base, ONBOARD).transform] == [Decode, Geofence, Separation, PlannerSwitch]
    assert [type(t) for t in flight_stack(base, OnboardConfig(separation="barrier", compile=False)).transform] == [
        Decode,
        Geofence,
        Barrier,
        PlannerSwitch,
    ]
    # the actors alone (no switch) fly no separation layer either; the layer off leaves the switch
    assert [type(t) for t in flight_stack(base, OnboardConfig(switch_m=0.0)).transform] == [Decode, Geofence]
    assert [type(t) for t in flight_stack(base, OnboardConfig(separation="none", compile=False)).transform] == [
        Decode,
        Geofence,
        PlannerSwitch,
    ]
    assert [type(t) for t in flight_stack(base, OnboardConfig(separation="reflex", compile=False)).transform] == [
        Decode,
        Geofence,
        Separation,
        PlannerSwitch,
    ]
    with pytest.raises(ValueError, match="separation_m"):
        OnboardConfig(separation_m=-1.0).validate()
    with pytest.raises(ValueError, match="neighbors"):
        Separation(GliderClusterEnv({"agents": 3, "clusters": 1, "neighbors": 0}, seed=0).layout, 600.0, 10.0)
    assert [type(t) for t in training_stack(base, ONBOARD).transform] == [Decode, Geofence, OverrideCost]
    with pytest.raises(ValueError, match="datalink"):
        PlannerSwitch(base.layout, None, 800.0, 100.0)
    with pytest.raises(ValueError, match="w_override"):
        OverrideCost(-1.0)
    with pytest.raises(ValueError, match="fence_m"):
        Geofence(base.layout, 0.0, 60.0)


def test_the_latch_is_reset_per_cluster():
    """A partial reset (the collector's, at the end of one cluster's episode) clears the latch of the reset
    clusters only; the others keep theirs. Two clusters fly the 45 deg crossing straight: both are switched."""
    one, scn = _crossing_45()
    base = GliderClusterEnv({"agents": 2, "clusters": 2, "neighbors": 1}, {"mode": "none"}, seed=0, datalink=True)
    both = {k: torch.cat([v, v]) if torch.is_tensor(v) and v.shape[:1] == (1,) else v for k, v in scn.items()}
    env = flight_stack(base, OnboardConfig(fence_m=0.0, switch_m=800.0, compile=False))
    flown = _fly(env, both, _straight_law(base), 19)  # up to 38 s, before the crossing at 40 s
    td = flown[:, -1]
    latch = td["agents", "switched"].squeeze(-1).clone()
    assert bool(latch[0].all()) and bool(latch[1].all())
    td.set("_reset", torch.tensor([[True], [False]]))
    after = env.reset(td)["agents", "switched"].squeeze(-1)
    assert not bool(after[0].any())
    assert torch.equal(after[1], latch[1])


def test_switch_reading_the_map_decides_as_predicting_it_again():
    """With the conflict map of the same gains in the stack, the switch takes the planner's choice from it and
    flies only the recoveries: the same flags and the same actions, over random actions in a crowded cluster."""
    from glider_torchrl.guidance.conflict_map import ConflictMap
    from glider_torchrl.guidance.policy import BASELINES

    base = _crowded_env()
    cmap = ConflictMap(base.layout, base.datalink, BASELINES["planner"])
    full = PlannerSwitch(base.layout, base.datalink, 1000.0, 100.0)
    reads = PlannerSwitch(base.layout, base.datalink, 1000.0, 100.0, read_map=True)
    switched = 0
    with torch.no_grad():
        for td in _random_decisions(base, 8, seed=5, full_rate=True, before=cmap._call):
            a, b = full(td.clone()), reads(td.clone())
            assert torch.equal(a["agents", "switch_active"], b["agents", "switch_active"])
            torch.testing.assert_close(a[ACTION], b[ACTION], rtol=0, atol=1e-6)
            switched += int(a["agents", "switch_active"].sum())
    assert switched > 0
    stack = flight_stack(base, OnboardConfig(conflict_map=True, switch_m=1000.0))
    assert [t.read_map for t in stack.transform if isinstance(t, PlannerSwitch)] == [True]
    other = flight_stack(base, OnboardConfig(conflict_map=True, switch_m=800.0))
    assert [t.read_map for t in other.transform if isinstance(t, PlannerSwitch)] == [False]
