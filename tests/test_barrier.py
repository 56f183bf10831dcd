"""The barrier filter (onboard.barrier): its barrier against a fine simulation of the joint backup, its one-step
invariance when every aircraft runs it, a head-on pair kept apart in the env, and no change where no pair is near."""

from __future__ import annotations

import math

import pytest
import torch

from glider_torchrl.env import GliderClusterEnv
from glider_torchrl.env.decoded import decode
from glider_torchrl.env.observation import datalink_layout, observation_layout
from glider_torchrl.keys import ACTION, DATALINK, LINK, OBS, OWN
from glider_torchrl.onboard.barrier import Barrier
from glider_torchrl.sim.config import ScenarioConfig
from glider_torchrl.sim.dynamics import step

CFG = ScenarioConfig(agents=2)
V, R_MAX, U_MAX = CFG.v_xy, CFG.yaw_rate_max, CFG.u_max


def still(x, y, t):
    return torch.zeros_like(x), torch.zeros_like(x)


def tracks(x, y, phi, r, t_go):
    """What each aircraft of world states [B, N] (m, rad, rad/s) has, as env.decoded gives it in still air: its own
    yaw rate and time to go, and every other aircraft's track in its body frame (rel m, relv m/s, yaw_rate)."""
    B, N = x.shape
    others = torch.tensor([[j for j in range(N) if j != i] for i in range(N)])  # [N, N - 1]
    cp, sp = torch.cos(phi).unsqueeze(-1), torch.sin(phi).unsqueeze(-1)
    dx, dy = x[:, others] - x.unsqueeze(-1), y[:, others] - y.unsqueeze(-1)
    vx, vy = V * torch.cos(phi), V * torch.sin(phi)
    dvx, dvy = vx[:, others] - vx.unsqueeze(-1), vy[:, others] - vy.unsqueeze(-1)
    body = lambda ax, ay: torch.stack([cp * ax + sp * ay, cp * ay - sp * ax], -1)  # noqa: E731
    st = dict(r=r, t_go=torch.full_like(x, float(t_go)))
    return st, dict(rel=body(dx, dy), relv=body(dvx, dvy), yaw_rate=r[:, others])


def barrier(horizon_s=15.0, margin_m=100.0, alpha=0.5, agents=2):
    cfg = ScenarioConfig(agents=agents)
    return Barrier(
        observation_layout(cfg),
        datalink_layout(cfg),
        margin_m=margin_m,
        alpha=alpha,
        range_m=40000.0,
        horizon_s=horizon_s,
    )


def test_the_barrier_is_the_joint_backups_closest_approach():
    """h + D, of a pair on its better joint backup (both turning left, or both right, at full yaw acceleration
    to full rate) over the window to t_go, against the same backups flown by the env's integrator at 0.05 s."""
    g = torch.Generator().manual_seed(0)
    n = 400
    x = torch.stack([torch.zeros(n), torch.rand(n, generator=g) * 16000 - 8000], -1).double()
    y = torch.stack([torch.zeros(n), torch.rand(n, generator=g) * 16000 - 8000], -1).double()
    phi = ((torch.rand(n, 2, generator=g) * 2 - 1) * math.pi).double()
    r = ((torch.rand(n, 2, generator=g) * 2 - 1) * R_MAX).double()
    t_go = 40.0
    bar = barrier(horizon_s=100.0)  # the window to t_go: the sampled paths, then the circles in closed form
    st, nb = tracks(x, y, phi, r, t_go)
    h = (
        bar.barriers(
            {k: v[:, :1] for k, v in st.items()},
            {k: v[:, :1] for k, v in nb.items()},
            torch.zeros(n, 1, dtype=torch.float64),
        )[0][:, 0, 0]
        + bar.D
    )
    best = torch.zeros(n, dtype=torch.float64)
    for sense in (1.0, -1.0):
        xx, yy, pp, rr = x, y, phi, r
        dmin = torch.hypot(xx[:, 1] - xx[:, 0], yy[:, 1] - yy[:, 0])
        for k in range(int(t_go / 0.05)):
            xx, yy, pp, rr = step(
                xx, yy, pp, rr, torch.full_like(xx, sense * U_MAX), k * 0.05, 0.05, 1, V, R_MAX, still
            )
            dmin = torch.minimum(dmin, torch.hypot(xx[:, 1] - xx[:, 0], yy[:, 1] - yy[:, 0]))
        best = torch.maximum(best, dmin)
    near = best < 5000.0
    assert int(near.sum()) > 50  # the draw holds close pairs, where the figure matters
    assert (h[near] - best[near]).abs().max() < 40.0  # m: the 0.05 s sampling and the chords' curvature


@pytest.mark.parametrize("seed", [0, 1])
def test_every_pair_keeps_h_nonnegative_for_one_step_when_every_aircraft_filters(seed):
    """Random states of 6 aircraft in a 12 km box where every pair's h >= 0 and every aircraft's filter finds an
    action meeting its condition, each aircraft on a random nominal action: after one decision flown by the true
    dynamics with every aircraft's filtered action, every pair's h at the collision radius (margin 0, from the new
    states) is still >= 0: the filter's margin covers the two aircraft of a pair moving in the same decision.
    Unfiltered, some pairs' h falls below 0. (Each pair's backup sense is its own, so a state where an aircraft
    finds no such action can exist; their share is bounded here.)"""
    g = torch.Generator().manual_seed(seed)
    B, N = 3000, 6
    x, y = torch.rand(B, N, generator=g) * 12000, torch.rand(B, N, generator=g) * 12000
    phi = (torch.rand(B, N, generator=g) * 2 - 1) * math.pi
    r = (torch.rand(B, N, generator=g) * 2 - 1) * R_MAX
    a = torch.rand(B, N, generator=g) * 2 - 1
    bar = barrier(agents=N)
    t_go = 60.0
    h0 = bar.barriers(*tracks(x, y, phi, r, t_go), a)[0]
    safe = (h0 >= 0).all(-1).all(-1)
    feasible = (bar.slack(*tracks(x, y, phi, r, t_go), a)[0] >= 0).any(-1).all(-1)
    assert int(safe.sum()) > 200 and float((feasible[safe]).float().mean()) > 0.9
    safe &= feasible
    x, y, phi, r, a = (t[safe] for t in (x, y, phi, r, a))
    flown, changed = bar.decide(*tracks(x, y, phi, r, t_go), a)

    def after(u):
        x1, y1, p1, r1 = step(x, y, phi, r, u * U_MAX, 0.0, CFG.dt, 4, V, R_MAX, still)
        return exact.barriers(*tracks(x1, y1, p1, r1, t_go - CFG.dt), torch.zeros_like(u))[0]

    exact = barrier(agents=N, margin_m=0.0)

    assert after(flown).amin() >= 0.0
    assert bool(changed.any())
    assert float(after(a).amin()) < 0.0  # the nominal actions alone break it: the filter did the work


def test_a_head_on_pair_keeps_half_a_kilometre_under_the_filter():
    """Two aircraft launched nose to nose 20 km apart with a 300 m offset, flying straight on: they pass within
    0.5 km; with each filtering its own action on its own observation and datalink, they keep 0.5 km."""
    env = GliderClusterEnv({"agents": 2, "clusters": 1, "neighbors": 1}, {"mode": "none"}, seed=0, datalink=True)
    scn = env.sample_scenario()
    scn.update(
        x0=torch.tensor([[30000.0, 50000.0]]),
        y0=torch.tensor([[40000.0, 40300.0]]),
        phi0=torch.tensor([[0.0, math.pi]]),
        xf=torch.tensor([[90000.0, 5000.0]]),
        yf=torch.tensor([[40000.0, 40300.0]]),
    )
    bar = Barrier(env.layout, env.datalink, margin_m=100.0, alpha=0.35, range_m=40000.0, horizon_s=15.0)
    seps, changed = {}, []
    for name in ("straight", "filtered"):
        td = env.load_scenario(scn)
        with torch.no_grad():
            for _ in range(12):  # 24 s: past the crossing
                a = torch.zeros(1, 2)
                if name == "filtered":
                    v = decode(env.layout, env.datalink, td[OBS], td[DATALINK])
                    a, ch = bar.decide(v[OWN], v[LINK], a)
                    changed.append(ch)
                td[ACTION] = a.unsqueeze(-1)
                nxt, td = env.step_and_maybe_reset(td)
                seps[name] = min(seps.get(name, 1e9), float(nxt["next", "agents", "info", "min_separation_km"].min()))
    assert seps["straight"] < 0.5 < seps["filtered"]
    assert torch.stack(changed).any(0).all()  # both aircraft acted


def test_the_filter_changes_nothing_where_no_pair_is_near():
    """Aircraft 30 km apart in a line abreast, flying the same way on any nominal action: every action is kept."""
    g = torch.Generator().manual_seed(3)
    B, N = 200, 5
    y = torch.arange(N, dtype=torch.float32).expand(B, N) * 30000.0
    x = torch.zeros(B, N)
    phi = (torch.rand(B, 1, generator=g) * 2 - 1).expand(B, N) * 0.3
    r = (torch.rand(B, N, generator=g) * 2 - 1) * R_MAX
    a = torch.rand(B, N, generator=g) * 2 - 1
    out, changed = barrier(agents=N, horizon_s=15.0).decide(*tracks(x, y, phi, r, 80.0), a)
    assert not bool(changed.any()) and torch.equal(out, a)


def test_bad_barrier_settings_name_the_field():
    from glider_torchrl.onboard import OnboardConfig

    for field, bad in (
        ("barrier_alpha", 0.0),
        ("barrier_margin_m", -1.0),
        ("barrier_horizon_s", 0.5),
        ("separation", "cone"),
    ):
        with pytest.raises(ValueError, match=field):
            OnboardConfig(**{field: bad}).validate()


def test_the_launch_floor_counts_only_pairs_no_control_keeps_apart():
    """sim.evasion.best_miss: nose to nose 1.2 km apart (0.9 s at the closing speed) no turn opens 0.5 km; 20 km
    apart, turning both the same way does. Line abreast 2 km apart, flying straight keeps the 2 km. Symmetric."""
    from glider_torchrl.sim.evasion import best_miss, floor_pairs

    cfg = ScenarioConfig(agents=2)
    x = torch.tensor([[0.0, 1200.0], [0.0, 20000.0], [0.0, 0.0]], dtype=torch.float64)
    y = torch.tensor([[0.0, 0.0], [0.0, 0.0], [0.0, 2000.0]], dtype=torch.float64)
    phi = torch.tensor([[0.0, math.pi], [0.0, math.pi], [0.3, 0.3]], dtype=torch.float64)
    m = best_miss(x, y, phi, cfg)
    assert float(m[0, 0, 1]) < 500.0 < float(m[1, 0, 1])
    assert float(m[2, 0, 1]) >= 2000.0 - 1e-6
    assert torch.equal(m, m.transpose(-1, -2))
    assert floor_pairs(x, y, phi, cfg, 500.0).tolist() == [1, 0, 0]


def test_checking_the_pairs_nearest_to_failing_decides_as_checking_every_pair():
    """At 48 aircraft in the launch box, the filter checks option by option only the 16 pairs whose lower bound
    (module docstring of onboard.barrier) is least: it decides exactly as checking all 47, and its bound proves
    every pair left out safe."""
    from glider_torchrl.guidance.policy import baseline_policy

    env = GliderClusterEnv({"agents": 48, "clusters": 2}, {"max": 30}, seed=2024, datalink=True)
    some, every = (Barrier(env.layout, env.datalink, 100.0, 0.3, 40000.0, 15.0, pairs=p) for p in (16, 47))
    td = env.reset()
    law = baseline_policy(env, "law")
    v = decode(env.layout, env.datalink, td[OBS], td[DATALINK])
    a = law.act(td[OBS])
    flown, changed = some.decide(v[OWN], v[LINK], a)
    assert torch.equal(flown, every.decide(v[OWN], v[LINK], a)[0]) and bool(changed.any())
    assert not bool(some.unchecked.any()) and every.unchecked is None


def test_the_launch_rule_leaves_no_pair_that_no_control_keeps_apart():
    """The straight-track launch rule (env.launch_clear_m / _s) over 20 rounds of 48 aircraft: no accepted launch
    holds a pair whose best miss is under the collision radius; without the rule such pairs are drawn."""
    from glider_torchrl.sim.evasion import floor_pairs

    counts = {}
    for clear_m in (1000.0, 0.0):
        env = GliderClusterEnv({"agents": 48, "clusters": 20, "launch_clear_m": clear_m}, seed=5)
        scn = env.sample_scenario()
        counts[clear_m] = int(
            floor_pairs(
                scn["x0"].double(), scn["y0"].double(), scn["phi0"].double(), env.cfg, env.cfg.collision_radius
            ).sum()
        )
    assert counts[1000.0] == 0 < counts[0.0]
