"""Target allocation (env.assignment): the target sets, the assignment against brute force, the decentralised
copies, the in-flight hysteresis, a lost aircraft, and the mission's figures against hand-computed values."""

from __future__ import annotations

import itertools
import math

import pytest
import torch
from torchrl.envs import Compose, TransformedEnv

from glider_torchrl.checks import ConfigError
from glider_torchrl.config import FlightEvents, compose, to_object
from glider_torchrl.env import GliderClusterEnv
from glider_torchrl.env.metrics import mission_summary, summarize, terminal_info
from glider_torchrl.eval.evaluate import evaluate
from glider_torchrl.guidance.policy import baseline_policy
from glider_torchrl.keys import MISSION, RETARGETED
from glider_torchrl.mission import TargetAllocation
from glider_torchrl.mission.allocation import allocate, solve, total_cost, unary_costs
from glider_torchrl.onboard.stack import OnboardConfig, allocation
from glider_torchrl.sim import scenario
from glider_torchrl.sim.config import ScenarioConfig, WindConfig


def cluster(mode="launch", agents=6, clusters=8, seed=3, wind=None, lose=None, datalink=False, **kw):
    return GliderClusterEnv(
        dict(agents=agents, clusters=clusters, assignment=mode, neighbors=min(3, agents - 1), **kw),
        wind or {"mode": "none"},
        seed=seed,
        lose=lose,
        datalink=datalink,
    )


def stacked(base, **onboard):
    return TransformedEnv(base, Compose(*allocation(base, OnboardConfig(**onboard))))


# ------------------------------------------------------------------------- the target sets
def test_every_mode_sees_the_same_target_sets_and_launches():
    envs = {m: cluster(m, wind={"mode": "gusty", "max": 30.0}) for m in ScenarioConfig.ASSIGNMENTS}
    for e in envs.values():
        e.reset()
    ref = envs["preassigned"]
    for e in envs.values():
        torch.testing.assert_close(e.x, ref.x)
        torch.testing.assert_close(e.phi, ref.phi)
        for k, v in ref.wind.params().items():  # the same wind fields too
            torch.testing.assert_close(e.wind.params()[k], v)
        key = lambda t: t[..., 0] * 1e6 + t[..., 1]  # noqa: E731  sort each set by x then y
        torch.testing.assert_close(
            e.targets.gather(1, key(e.targets).argsort(-1).unsqueeze(-1).expand(-1, -1, 2)),
            ref.targets.gather(1, key(ref.targets).argsort(-1).unsqueeze(-1).expand(-1, -1, 2)),
        )
    # random hands the set out in a random order: few aircraft get the target drawn beside them
    r = envs["random"]
    own = (r.targets - ref.targets).abs().sum(-1) < 1e-3
    assert float(own.float().mean()) < 0.4


def test_the_set_holds_a_reachable_assignment_that_the_allocation_finds():
    """The draw's own pairing is reachable (sim.scenario's window), so the launch assignment's reach and excess
    cost is zero in every cluster, under the worst wind of the draw."""
    wind = {"mode": "gusty", "max": 30.0}
    env = cluster("random", agents=12, clusters=16, wind=wind)
    td = env.reset()
    m = env.mission.mission(td[MISSION][:, 0])
    c, U = unary_costs(m, env.cfg, 30.0, 5.0)
    index = solve(c, U, m["lost"], m["target"])
    assert float(c.gather(-1, index.unsqueeze(-1)).sum()) == 0.0
    assert sorted(index[0].tolist()) == list(range(12))  # a permutation: every target covered once
    # and the random order is not: some aircraft of some cluster cannot reach theirs within the window
    lo, hi = scenario.path_window(env.cfg, WindConfig(**wind))
    from glider_torchrl.sim.dynamics import turn_then_straight_length

    length = turn_then_straight_length(env.x, env.y, env.phi, env.xf, env.yf, env.cfg.turn_radius)
    assert bool(((length > hi) | (length < lo)).any())


# ------------------------------------------------------------------------- the assignment
def brute_force(c, U, lost):
    """Minimum of sum c over alive aircraft + U over uncovered targets, over every injective map."""
    alive = [i for i in range(c.shape[0]) if not lost[i]]
    best = math.inf
    for cols in itertools.permutations(range(c.shape[1]), len(alive)):
        cost = sum(float(c[i, j]) for i, j in zip(alive, cols)) + sum(
            float(U[j]) for j in range(c.shape[1]) if j not in cols
        )
        best = min(best, cost)
    return best


def test_the_assignment_is_the_minimum_over_every_permutation():
    g = torch.Generator().manual_seed(0)
    P, N = 12, 5
    c = torch.rand(P, N, N, generator=g) * 5
    U = torch.rand(P, N, generator=g) * 4 + 1
    lost = torch.zeros(P, N, dtype=torch.bool)
    lost[::3, 1] = True  # some problems with a lost aircraft: rectangular, one target left uncovered
    lost[::4, 3] = True
    fallback = torch.arange(N).expand(P, N)
    index = solve(c, U, lost, fallback)
    for p in range(P):
        alive = ~lost[p]
        got = float(c[p][alive].gather(-1, index[p][alive].unsqueeze(-1)).sum())
        covered = torch.zeros(N, dtype=torch.bool)
        covered[index[p][alive]] = True
        got += float(U[p][~covered].sum())
        assert got == pytest.approx(brute_force(c[p], U[p], lost[p]), abs=1e-5)
        assert sorted(index[p].tolist()) == list(range(N))  # lost aircraft keep a target nobody else flies to


def test_the_cost_of_an_assignment_by_hand():
    """Two aircraft at x = 0, heading east (t_go = 100 s, v_xy = 680 m/s, no wind): the path they surely fly is
    68 km - 2 km of margin = 66 km, and at most 25% of 68 km may be excess (lo = 51 km). Target 0 lies 70 km
    straight ahead of aircraft 0 (4 km short), target 1 40 km ahead of aircraft 1 (11 km of excess past lo)."""
    m = dict(
        x=torch.zeros(1, 2),
        y=torch.tensor([[0.0, 30000.0]]),
        phi=torch.zeros(1, 2),
        lost=torch.zeros(1, 2, dtype=torch.bool),
        target=torch.tensor([[0, 1]]),
        tx=torch.tensor([[70000.0, 40000.0]]),
        ty=torch.tensor([[0.0, 30000.0]]),
        value=torch.ones(1, 2),
        t_go=torch.tensor([100.0]),
        wx=torch.zeros(1, 2),
        wy=torch.zeros(1, 2),
    )
    cfg = ScenarioConfig(agents=2)
    c, U = unary_costs(m, cfg, 0.0, 5.0)
    assert float(c[0, 0, 0]) == pytest.approx(4.0, abs=1e-3)  # short by 70 - 66 km
    assert float(c[0, 1, 1]) == pytest.approx(11.0, abs=1e-3)  # excess past lo: 51 - 40 km
    assert U.tolist() == [[5.0, 5.0]]
    assert float(total_cost(m, m["target"], c, U)[0]) == pytest.approx(15.0, abs=1e-3)
    lost = dict(m, lost=torch.tensor([[False, True]]))
    assert float(total_cost(lost, m["target"], c, U)[0]) == pytest.approx(4.0 + 5.0, abs=1e-3)  # target 1 uncovered
    # in flight the reach is v_xy t_go = 68 km and there is no excess term: target 0 is 2 km short, target 1 free
    cf, _ = unary_costs(m, cfg, 0.0, 5.0, in_flight=True)
    assert float(cf[0, 0, 0]) == pytest.approx(2.0, abs=1e-3) and float(cf[0, 1, 1]) == 0.0


def test_survivors_cover_the_most_valuable_targets():
    """Three aircraft, equally able to reach three targets of values 5, 1 and 3; one is lost: the two left cover
    the targets worth 5 and 3."""
    m = dict(
        x=torch.tensor([[0.0, 0.0, 0.0]]),
        y=torch.tensor([[0.0, 5000.0, 10000.0]]),
        phi=torch.zeros(1, 3),
        lost=torch.tensor([[False, True, False]]),
        target=torch.tensor([[0, 1, 2]]),
        tx=torch.tensor([[60000.0, 60000.0, 60000.0]]),
        ty=torch.tensor([[0.0, 5000.0, 10000.0]]),
        value=torch.tensor([[5.0, 1.0, 3.0]]),
        t_go=torch.tensor([100.0]),
        wx=torch.zeros(1, 3),
        wy=torch.zeros(1, 3),
    )
    index, cost, current = allocate(m, ScenarioConfig(agents=3), 0.0, 5.0)
    covered = set(index[0, [0, 2]].tolist())
    assert covered == {0, 2}
    # the target worth 1 of 3 (mean value 3) uncovered costs 1/3 * 5 km; the broadcast's own assignment too
    assert float(cost[0]) == pytest.approx(5.0 / 3.0, abs=1e-5)
    assert float(current[0]) == pytest.approx(5.0 / 3.0, abs=1e-5)


# ------------------------------------------------------------------------- decentralised, onboard
def test_every_aircraft_copy_agrees_and_reads_only_its_own_row():
    env = stacked(cluster("launch", agents=8, clusters=6, wind={"mode": "gusty", "max": 30.0}))
    td = env.reset()
    layer = env.transform[0]
    copies, cost, _ = layer.decide(td[MISSION])
    assert torch.equal(copies, copies[:, :1].expand_as(copies))  # every aircraft's copy is the same assignment
    assert torch.equal(layer.own(copies), env.base_env.target_index)  # and each flies its own row of it
    # aircraft 0's copy depends on its own row only: giving the others another cluster's broadcast leaves it
    scrambled = td[MISSION].clone()
    scrambled[:, 1:] = scrambled.roll(1, 0)[:, 1:]
    again, _, _ = layer.decide(scrambled)
    assert torch.equal(again[:, 0], copies[:, 0])


def test_the_first_observation_shows_the_allocated_target():
    env = stacked(cluster("launch"))
    td = env.reset()
    base = env.base_env
    xf = base.targets[..., 0].gather(1, base.target_index)
    torch.testing.assert_close(base.xf, xf)
    tgt = base.layout.own_state(td["agents", "observation"])
    torch.testing.assert_close(tgt["xf"], base.xf, rtol=0, atol=0.05)
    torch.testing.assert_close(tgt["yf"], base.yf, rtol=0, atol=0.05)
    assert not bool(td[RETARGETED].any())
    # the path error the next step's r_d (Eq. 6) starts from is measured to the allocated target
    d = td["agents", "info", "path_error_km"].squeeze(-1)
    torch.testing.assert_close(base.d_prev, d)


def fly(env, policy=None, steps=None):
    with torch.no_grad():
        return env.rollout(steps or env.base_env.max_steps, policy, break_when_any_done=False)


def test_in_flight_allocation_keeps_the_assignment_without_a_reason():
    """Dynamic, still air, no loss: the launch assignment stays (the hysteresis), and the flight is the one
    `launch` flies."""
    envs = {m: stacked(cluster(m, agents=4, clusters=4)) for m in ("launch", "dynamic")}
    out = {m: fly(e, baseline_policy(e, "law")) for m, e in envs.items()}
    assert not bool(out["dynamic"]["next", "agents", "retargeted"].any())
    torch.testing.assert_close(
        out["dynamic"]["next", "agents", "info", "distance_km"], out["launch"]["next", "agents", "info", "distance_km"]
    )


def test_a_lost_aircraft_target_is_taken_over_in_flight_and_stays_uncovered_at_launch():
    """Values 8, 8, 8, 1 and one aircraft lost at 20 s: under `launch` the lost aircraft's target stays
    uncovered; under `dynamic` the survivors reallocate once, at the loss, and wherever the lost target was worth 8
    and a survivor can take it over, the target worth 1 is the one left: less value uncovered, never more."""
    values = [8.0, 8.0, 8.0, 1.0]
    res = {}
    for mode in ("launch", "dynamic"):
        env = stacked(cluster(mode, agents=4, clusters=8, lose=(1, 20.0), target_values=values))
        td = fly(env, baseline_policy(env, "law"))
        base = env.base_env
        assert base.lost.sum(-1).tolist() == [1] * 8
        covered = torch.zeros(8, 4).scatter_add(-1, base.target_index, (~base.lost).float()) > 0
        res[mode] = (td["next", "agents", "retargeted"].squeeze(-1), covered)
    flags, covered = res["dynamic"]
    events = flags.any(-1)  # [B, T]
    assert int(events.sum(-1).max()) <= 1  # at most one reassignment per round: at the loss
    assert int(events[:, :9].sum()) == 0  # none before it (the step that ends at 20 s is the 10th)
    flags_l, covered_l = res["launch"]
    assert not bool(flags_l.any())
    assert (~covered_l).sum(-1).tolist() == [1] * 8  # exactly the lost aircraft's target
    v = torch.tensor(values)
    left, left_l = (v * ~covered).sum(-1), (v * ~covered_l).sum(-1)  # [B] value uncovered per round
    assert bool((left <= left_l).all()) and float(left.sum()) < float(left_l.sum())
    assert int(events.sum()) == int((left < left_l).sum())  # a reassignment exactly where it uncovered less


def test_a_prohibitive_switch_cost_means_no_reassignment():
    env = stacked(
        cluster("dynamic", agents=4, clusters=4, dt=10.0, lose=(1, 20.0), target_values=[8, 1, 1, 1]),
        assign_switch_km=1000.0,
    )
    td = fly(env, baseline_policy(env, "law"))
    assert not bool(td["next", "agents", "retargeted"].any())


# ------------------------------------------------------------------------- a lost aircraft leaves the world
def test_a_lost_aircraft_leaves_every_pair():
    """Two aircraft head-on 2 km apart close at 1360 m/s and meet within the first 2 s step: a collision; with
    one lost at t = 0 there is none, it is parked out of the other's observation, and flagged lost."""

    def head_on(lose):
        env = GliderClusterEnv(
            dict(agents=2, clusters=1, neighbors=1, assignment="launch"), {"mode": "none"}, seed=0, lose=lose
        )
        scn = env.sample_scenario()
        scn.update(
            x0=torch.tensor([[40000.0, 42000.0]]),
            y0=torch.tensor([[30000.0, 30000.0]]),
            phi0=torch.tensor([[0.0, math.pi]]),
        )
        env.load_scenario(scn)
        return env, env.step(env.load_scenario(scn).set(("agents", "action"), torch.zeros(1, 2, 1)))["next"]

    _, hit = head_on(None)
    assert float(hit["agents", "info", "collisions"].sum()) == 2.0
    env, nxt = head_on((1, 0.0))
    info = nxt["agents", "info"]
    assert float(info["collisions"].sum()) == 0.0
    assert info["lost"].squeeze(-1).sum().item() == 1.0
    nd = env.layout.get(nxt["agents", "observation"], "neighbor_distance") * env.cfg.neighbor_scale
    assert bool((nd > 0.9e6).all())  # each sees the other parked out of range
    m = env.mission.mission(nxt[MISSION][:, 0])
    assert m["lost"].sum().item() == 1
    # the terminal figures carry the flag, so the lost aircraft is left out of the miss figures
    t = terminal_info(env.rollout(env.max_steps, break_when_any_done=False))
    assert t["lost"].sum().item() == 1


def test_loss_option_errors_name_the_field():
    ev = FlightEvents(lose_aircraft="1@30")
    assert ev.loss(12, 100.0) == (1, 30.0)
    assert FlightEvents().loss(12, 100.0) is None
    for bad in ("12@30", "0@30", "1@100", "1@-1", "x@3", "1"):
        with pytest.raises(ConfigError, match="events.lose_aircraft"):
            FlightEvents(lose_aircraft=bad).loss(12, 100.0)
    with pytest.raises(ConfigError, match="env.assignment"):
        to_object(compose("evaluate", ["env.assignment=nearest"]))
    with pytest.raises(ConfigError, match="env.target_values"):
        to_object(compose("evaluate", ["env.assignment=launch", "env.target_values=[1,2]"]))
    with pytest.raises(ConfigError, match="env.target_values"):
        to_object(compose("evaluate", ["env.target_values=[1,1,1,1,1,1,1,1,1,1,1,1]"]))  # preassigned
    with pytest.raises(ConfigError, match="onboard.assign_switch_km"):
        to_object(compose("evaluate", ["onboard.assign_switch_km=-1"]))


# ------------------------------------------------------------------------- the mission's figures
def test_mission_figures_by_hand():
    """One cluster of 3: aircraft 0 lands 1 km from target 1 (its own), aircraft 1 is lost, aircraft 2 lands 6 km
    from target 0 (its own) but 2 km from target 2. Values 1, 2, 5."""
    pos = torch.tensor([[[50000.0, 1000.0], [0.0, 0.0], [70000.0, 2000.0]]])
    targets = torch.tensor([[[70000.0, 8000.0], [50000.0, 0.0], [70000.0, 0.0]]])
    values = torch.tensor([[1.0, 2.0, 5.0]])
    out = mission_summary(pos, torch.tensor([[False, True, False]]), targets, values, torch.tensor([[1, 2, 0]]))
    assert out["mission_success"] == pytest.approx(2 / 3)  # targets 1 and 2 reached (2 by aircraft 2, not its own)
    assert out["value_success"] == pytest.approx(7 / 8)
    assert out["value_uncovered"] == pytest.approx(5 / 8)  # target 2's aircraft was lost
    assert out["covered_mean_miss_km"] == pytest.approx((1.0 + 6.0) / 2)
    assert out["lost_aircraft"] == 1
    s = summarize(
        torch.tensor([[1.0, 50.0, 6.0]]),
        torch.zeros(1, 3),
        torch.zeros(1, 3),
        torch.ones(1, 3),
        lost=torch.tensor([[False, True, False]]),
    )
    assert s["mean_miss_km"] == pytest.approx(3.5) and s["hit_rate"] == pytest.approx(0.5)


def test_evaluate_reports_the_mission_for_both_policies(tmp_path):
    cfg = to_object(
        compose(
            "evaluate",
            [
                "env=tiny",
                "agents=3",
                "env.assignment=dynamic",
                "rounds=3",
                "env.target_values=[3,2,1]",
                "events.lose_aircraft=1@20",
            ],
        ),
        fit_neighbors=True,
    )
    lose = cfg.events.loss(3, cfg.env.t_f)
    report = evaluate(
        cfg.env,
        cfg.wind,
        cfg.reward,
        policy="baseline",
        checkpoint=None,
        rounds=3,
        seed=5,
        out_dir=tmp_path,
        figures=False,
        trajectories=True,
        lose=lose,
        baseline="law",
    )
    for key in (
        "mission_success",
        "value_success",
        "value_uncovered",
        "covered_mean_miss_km",
        "reassignments_per_round",
        "retargeted_aircraft_per_round",
    ):
        assert key in report, key
    assert report["lost_aircraft"] == 3 and report["scenario"]["lose_aircraft"] == [1, 20.0]
    assert "mission success" in (tmp_path / "report.md").read_text()
    import numpy as np

    z = np.load(tmp_path / "trajectories.npz")
    assert z["baseline/assigned_target"].shape == (3, 11, 3, 2) and z["target_set"].shape == (3, 3, 2)


def test_the_allocation_layer_needs_the_mission():
    with pytest.raises(ValueError, match="mission"):
        TargetAllocation(None, 30.0, 5.0, True, 10.0, 1.0)
    env = cluster("preassigned")
    with pytest.raises(ConfigError, match="env.assignment"):
        env.retarget(torch.zeros(8, 6, dtype=torch.long))
    assert allocation(env, OnboardConfig()) == []


def test_the_trainers_envs_fly_the_allocation(tmp_path):
    """The default run's version of the slow test below (no training): under env.assignment=launch the training
    and evaluation envs of the trainer allocate, so their first observation shows the allocated target, and the
    actors are saved with the scenario."""
    from glider_torchrl.rl.trainer import Trainer

    cfg = to_object(
        compose("train", ["experiment=[scratch,tiny]", "env.assignment=launch", "logger=none", "progress=false"])
    )
    tr = Trainer(cfg, tmp_path)
    tr.maddpg.collector.shutdown()
    for env in (tr.env, tr.eval_env):
        assert any(isinstance(t, TargetAllocation) for t in env.transform)
        td, base = env.reset(), env.base_env
        torch.testing.assert_close(base.xf, base.targets[..., 0].gather(1, base.target_index))
        torch.testing.assert_close(base.layout.own_state(td["agents", "observation"])["xf"], base.xf, rtol=0, atol=0.05)
    assert tr.actors_payload()["env"]["assignment"] == "launch"


@pytest.mark.slow
def test_training_flies_the_allocation_too(tmp_path):
    """experiment=tiny with env.assignment=launch trains end to end through the allocation layer (the teacher's
    round, the evaluations), and its checkpoint keeps the scenario it was trained on."""
    from glider_torchrl.rl.checkpoint import load_actors
    from glider_torchrl.rl.trainer import Trainer

    cfg = to_object(compose("train", ["experiment=tiny", "env.assignment=launch", "logger=none", "progress=false"]))
    Trainer(cfg, tmp_path).train()
    _, payload = load_actors(tmp_path / "actors.pt")
    assert payload["env"]["assignment"] == "launch"
