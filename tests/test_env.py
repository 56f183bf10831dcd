"""Tests of `GliderClusterEnv` against independent truth: closed-form kinematics (Eq. 1), the
terminal time t_f = z0/v_z (Eq. 3), hand-computed reward values (Eqs. 4-10 and r_a), TorchRL's
spec checker, the observation and datalink layouts, partial resets, seeding, batching and
configuration errors.

Every env here is small (a few aircraft, a few clusters) so the file runs in seconds on a CPU. The state
tensors x, y, z, phi, r, xf, yf, t, a_prev, d_prev of the env are public and are set or read directly
where a test needs a hand-made geometry; nothing private is touched.
"""

from __future__ import annotations

import math
import re
import warnings

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs, step_mdp

from glider_torchrl.checks import ConfigError
from glider_torchrl.config import EnvConfig
from glider_torchrl.env import GliderClusterEnv, datalink_layout, observation_layout, reward
from glider_torchrl.env.reward import RewardConfig
from glider_torchrl.onboard import OnboardConfig
from glider_torchrl.sim import dynamics
from glider_torchrl.sim.config import ScenarioConfig
from glider_torchrl.sim.scenario import path_window, straight_track_clearance

V_XY, V_Z, Z0, DT = 680.0, 150.0, 15000.0, 2.0  # the defaults of ScenarioConfig, written out by hand
T_STEPS = 50  # z0 / v_z / dt = 15000 / 150 / 2
R_MAX = 3 * 9.80665 / 680  # rad/s, n g / v with n = 3
# the paper's reward constants (conf/reward/paper.yaml); RewardConfig()'s defaults are the project's recipe
PAPER_REWARD = {"M": -10.0, "d_gain": 0.1, "terminal_gain": 1.0, "shaping_inside_window": False, "w_override": 0.0}


# ---------------------------------------------------------------------------------------- helpers
def make_env(
    agents: int = 3, clusters: int = 2, wind=None, reward_cfg=None, seed: int = 0, datalink: bool = False, **env_kw
):
    """A small env; `neighbors` defaults to min(3, agents - 1) so any agent count is valid; no wind
    unless asked for."""
    env_kw.setdefault("neighbors", min(3, agents - 1))
    return GliderClusterEnv(
        env=dict(agents=agents, clusters=clusters, **env_kw),
        wind=wind if wind is not None else {"mode": "none"},
        reward_cfg=reward_cfg,
        seed=seed,
        datalink=datalink,
    )


def act(env, td, action):
    """Step env from td with `action` (a scalar, [B, N] or [B, N, 1]).
    Returns (the "next" tensordict, the tensordict for the following step)."""
    B, N = env.batch_size[0], env.n_agents
    a = torch.as_tensor(action, dtype=torch.float32)
    if a.dim() == 0:
        a = a.expand(B, N)
    if a.dim() == 2:
        a = a.unsqueeze(-1)
    td = td.clone()
    td.set(("agents", "action"), a.clone())
    out = env.step(td)
    return out["next"], step_mdp(out)


def action_stream(steps: int, B: int, N: int, seed: int = 123, scale: float = 1.0):
    """A fixed sequence of random actions [steps, B, N] in [-scale, scale]."""
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(steps, B, N, generator=g) * 2 - 1) * scale


def run_episode(env, td, actions):
    """Step through `actions` [T, B, N]; returns stacked observations, rewards, x, y of every step."""
    obs, rew, xs, ys = [], [], [], []
    for a in actions:
        nxt, td = act(env, td, a)
        obs.append(nxt["agents", "observation"])
        rew.append(nxt["agents", "reward"])
        xs.append(env.x.clone())
        ys.append(env.y.clone())
    return torch.stack(obs), torch.stack(rew), torch.stack(xs), torch.stack(ys)


def wrapped(a):
    return torch.atan2(torch.sin(a), torch.cos(a))


def info(nxt, name):
    return nxt["agents", "info", name].squeeze(-1)


def wind_grid(env, cluster: int, t: float, nx: int, ny: int):
    """Wind (m/s) of one cluster on a regular nx x ny grid over the task space at time t (s), evaluated
    through the env's public wind field (the same call the dynamics make)."""
    gx = torch.linspace(0, env.cfg.space_x, nx)
    gy = torch.linspace(0, env.cfg.space_y, ny)
    X, Y = torch.meshgrid(gx, gy, indexing="xy")
    B = env.batch_size[0]
    wx, wy = env.wind(X.reshape(1, -1).expand(B, -1).contiguous(), Y.reshape(1, -1).expand(B, -1).contiguous(), t)
    return wx[cluster].reshape(ny, nx), wy[cluster].reshape(ny, nx)


def with_start(env, x0, y0, phi0=None, xf=None, yf=None):
    """A drawn scenario of env with the launch (and targets) of cluster 0 replaced by hand-made ones."""
    scn = env.sample_scenario()
    n = env.n_agents
    scn["x0"][0] = torch.as_tensor(x0, dtype=torch.float32)
    scn["y0"][0] = torch.as_tensor(y0, dtype=torch.float32).expand(n)
    scn["phi0"][0] = 0.0 if phi0 is None else torch.as_tensor(phi0, dtype=torch.float32)
    if xf is not None:
        scn["xf"][0], scn["yf"][0] = torch.as_tensor(xf, dtype=torch.float32), torch.as_tensor(yf, dtype=torch.float32)
    return scn


# ---------------------------------------------------------------------------------- 1. TorchRL specs
@pytest.mark.parametrize("mode", ["constant", "gusty"])
@pytest.mark.parametrize("agents,clusters", [(3, 1), (12, 4)])
def test_check_env_specs(mode, agents, clusters):
    env = make_env(agents=agents, clusters=clusters, wind={"mode": mode, "max": 30})
    check_env_specs(env, seed=3)
    assert env.batch_size == torch.Size([clusters])
    assert env.observation_spec["agents", "observation"].shape == (clusters, agents, env.obs_dim)
    assert env.action_spec["agents", "action"].shape == (clusters, agents, 1)
    assert ("agents", "datalink") not in env.observation_spec.keys(True)  # only with datalink=True


def test_check_env_specs_with_the_datalink():
    env = make_env(agents=5, clusters=2, neighbors=2, wind={"mode": "gusty", "max": 30}, datalink=True)
    check_env_specs(env, seed=3)
    # every other aircraft: 2 + 2 + 1 + 1 + 2 + 1 = 9 features for each of the N - 1 = 4
    assert env.datalink.width == 36 and env.datalink.k == 4
    assert env.observation_spec["agents", "datalink"].shape == (2, 5, 36)


# --------------------------------------------------------------------------- 2. straight flight, no wind
def test_no_wind_zero_action_is_a_straight_line():
    env = make_env(agents=4, clusters=3)
    td = env.reset()
    x0, y0, phi0 = env.x.double(), env.y.double(), env.phi.clone()
    assert env.max_steps == T_STEPS
    for k in range(1, env.max_steps + 1):
        _, td = act(env, td, 0.0)
        t = k * DT
        torch.testing.assert_close(env.x.double(), x0 + V_XY * t * torch.cos(phi0.double()), rtol=0, atol=0.3)
        torch.testing.assert_close(env.y.double(), y0 + V_XY * t * torch.sin(phi0.double()), rtol=0, atol=0.3)
        torch.testing.assert_close(env.phi, phi0, rtol=0, atol=1e-6)
        assert torch.all(env.r == 0)
    # 100 s at 680 m/s: 68 km of ground track for every aircraft
    dist = torch.hypot(env.x.double() - x0, env.y.double() - y0)
    torch.testing.assert_close(dist, torch.full_like(dist, 68000.0), rtol=0, atol=0.3)


def test_load_scenario_sets_the_initial_state_exactly():
    env = make_env(agents=3, clusters=2)
    scn = env.sample_scenario()
    td = env.load_scenario(scn)
    assert torch.equal(env.x, scn["x0"]) and torch.equal(env.y, scn["y0"]) and torch.equal(env.phi, scn["phi0"])
    assert torch.equal(env.xf, scn["xf"]) and torch.equal(env.yf, scn["yf"])
    assert torch.all(env.z == Z0) and torch.all(env.r == 0) and torch.all(env.t == 0)
    assert td["agents", "observation"].shape == (2, 3, env.obs_dim)


def test_turn_then_straight_length_by_hand():
    R = 10000.0
    f = lambda *v: torch.tensor(v, dtype=torch.float64)  # noqa: E731
    z = f(0.0)
    L = lambda tx, ty, phi=0.0: dynamics.turn_then_straight_length(z, z, f(phi), f(tx), f(ty), R)  # noqa: E731
    torch.testing.assert_close(L(30000.0, 0.0), f(30000.0))  # dead ahead: straight
    torch.testing.assert_close(L(R, R), f(math.pi * R / 2))  # quarter circle to the left
    torch.testing.assert_close(L(R, -R), f(math.pi * R / 2))  # and to the right
    torch.testing.assert_close(L(0.0, 2 * R), f(math.pi * R))  # half circle
    torch.testing.assert_close(L(0.0, 30000.0, math.pi / 2), f(30000.0))  # heading +y, target on +y
    # quarter turn to the left then 20 km straight: target (R, R + 20 km)
    torch.testing.assert_close(L(R, R + 20000.0), f(math.pi * R / 2 + 20000.0))
    # (0, R) is the centre of the left circle: only a right turn of 300 deg, then sqrt(3) R straight
    torch.testing.assert_close(L(0.0, R), f(5 * math.pi * R / 3 + math.sqrt(3) * R))


def test_sampled_scenarios_respect_the_boxes_and_are_reachable():
    env = make_env(agents=12, clusters=8, wind={"mode": "gusty", "max": 30}, seed=3)
    c = env.cfg
    scn = env.sample_scenario()
    x0, y0, phi0, xf, yf = (scn[k].double() for k in ("x0", "y0", "phi0", "xf", "yf"))
    assert torch.all((x0 >= 5000) & (x0 <= 35000) & (y0 >= 15000) & (y0 <= 60000))
    assert torch.all(phi0.abs() <= math.radians(60) + 1e-6)
    assert torch.all((xf >= 30000) & (xf <= 100000) & (yf >= 5000) & (yf <= 70000))
    lo, hi = path_window(c, env.wind_cfg)
    assert (lo, hi) == pytest.approx((0.75 * 68000.0, 68000.0 - 3000.0 - 2000.0))
    L = dynamics.turn_then_straight_length(x0, y0, phi0, xf, yf, V_XY / R_MAX)
    assert torch.all(L >= lo - 1.0) and torch.all(L <= hi + 1.0)
    eye = torch.eye(12, dtype=torch.bool)
    for px, py, sep in ((x0, y0, 3000.0), (xf, yf, 3000.0)):
        d = torch.hypot(px[:, :, None] - px[:, None, :], py[:, :, None] - py[:, None, :]).masked_fill(eye, 1e9)
        assert d.min() >= sep - 1e-3
    # the wind parameters of the draw are bounded as documented
    assert torch.all(scn["wind_mean"].norm(dim=-1) <= 0.6 * 30 + 1e-4)
    assert torch.all(scn["wind_amp"].norm(dim=-1).sum(-1) <= 0.4 * 30 + 1e-4)


def test_launch_tracks_keep_clear_for_launch_clear_s():
    # checked by brute force: both aircraft flown straight, positions sampled every 0.05 s over 10 s
    env = make_env(agents=12, clusters=16, seed=5)
    assert (env.cfg.launch_clear_m, env.cfg.launch_clear_s) == (1000.0, 10.0)
    scn = env.sample_scenario()
    t = torch.arange(0.0, 10.0 + 1e-9, 0.05, dtype=torch.float64)[:, None, None]
    x0, y0, phi0 = (scn[k].double()[None] for k in ("x0", "y0", "phi0"))
    x, y = x0 + V_XY * t * torch.cos(phi0), y0 + V_XY * t * torch.sin(phi0)  # [T, b, n]
    d = torch.hypot(x[..., :, None] - x[..., None, :], y[..., :, None] - y[..., None, :])
    d = d.masked_fill(torch.eye(12, dtype=torch.bool), 1e9)
    assert d.min() >= 1000.0 - 1e-3
    # without the rule the same draw does produce such launches: the check is not vacuous
    env0 = make_env(agents=12, clusters=16, seed=5, launch_clear_m=0.0)
    scn0 = env0.sample_scenario()
    x0, y0, phi0 = (scn0[k].double()[None] for k in ("x0", "y0", "phi0"))
    x, y = x0 + V_XY * t * torch.cos(phi0), y0 + V_XY * t * torch.sin(phi0)
    d0 = torch.hypot(x[..., :, None] - x[..., None, :], y[..., :, None] - y[..., None, :])
    assert d0.masked_fill(torch.eye(12, dtype=torch.bool), 1e9).min() < 1000.0


def test_straight_track_clearance_by_hand():
    # A at (0, 0) heading +x, B at (10 km, 1 km) heading -x: closing at 1360 m/s, passes 1 km abeam
    # at t = 10000 / 1360 = 7.35 s; within 5 s the gap is hypot(10000 - 5 * 1360, 1000) m
    x, y = torch.tensor([[0.0, 10000.0]]), torch.tensor([[0.0, 1000.0]])
    phi = torch.tensor([[0.0, math.pi]])
    d = straight_track_clearance(x, y, phi, 680.0, 10.0)
    assert d[0, 0, 1].item() == pytest.approx(1000.0, abs=1e-2) and d[0, 1, 0].item() == pytest.approx(1000.0, abs=1e-2)
    d5 = straight_track_clearance(x, y, phi, 680.0, 5.0)
    assert d5[0, 0, 1].item() == pytest.approx(math.hypot(10000.0 - 5 * 1360.0, 1000.0), abs=1e-2)
    # parallel tracks keep their launch distance
    dp = straight_track_clearance(x, y, torch.zeros(1, 2), 680.0, 10.0)
    assert dp[0, 0, 1].item() == pytest.approx(math.hypot(10000.0, 1000.0), rel=1e-6)


# ------------------------------------------------------------------------------------ 3. constant wind
def test_constant_wind_drift_is_w_times_t():
    wind = {"mode": "constant", "max": 30}
    windy, calm = make_env(agents=3, clusters=4, wind=wind), make_env(agents=3, clusters=4, wind=wind)
    scn = windy.sample_scenario()
    calm_scn = dict(scn, wind_mean=torch.zeros_like(scn["wind_mean"]))
    td_w, td_c = windy.load_scenario(scn), calm.load_scenario(calm_scn)
    w = windy.wind.mean.double()  # [B, 2], m/s
    speed = w.norm(dim=-1)
    assert torch.all(speed <= 30.0 + 1e-4) and torch.all(speed > 0)
    assert torch.all(calm.wind.mean == 0)
    for k in range(1, T_STEPS + 1):
        _, td_w = act(windy, td_w, 0.0)
        _, td_c = act(calm, td_c, 0.0)
        if k % 10 == 0:
            t = k * DT
            torch.testing.assert_close(
                windy.x.double() - calm.x.double(), (w[:, :1] * t).expand(4, 3), rtol=0, atol=0.3
            )
            torch.testing.assert_close(
                windy.y.double() - calm.y.double(), (w[:, 1:] * t).expand(4, 3), rtol=0, atol=0.3
            )
    # t_f = 100 s: the drift at the end is 100 w
    drift = torch.stack([windy.x - calm.x, windy.y - calm.y], -1).double()
    torch.testing.assert_close(drift, 100.0 * w.unsqueeze(1).expand(4, 3, 2), rtol=0, atol=0.3)
    # the wind does not turn the aircraft
    torch.testing.assert_close(windy.phi, calm.phi, rtol=0, atol=0)


def test_constant_wind_is_uniform_in_space_and_time():
    env = make_env(agents=3, clusters=2, wind={"mode": "constant", "max": 30})
    env.reset()
    assert env.wind.mean[1].norm() > 0
    for t in (0.0, 37.0, 100.0):
        wx, wy = wind_grid(env, 1, t, nx=5, ny=4)
        assert torch.all(wx == env.wind.mean[1, 0]) and torch.all(wy == env.wind.mean[1, 1])


def test_gusty_wind_is_bounded_and_varies():
    env = make_env(agents=3, clusters=4, wind={"mode": "gusty", "max": 30})
    env.reset()
    speeds = []
    for t in (0.0, 50.0, 100.0):
        for b in range(4):
            wx, wy = wind_grid(env, b, t, nx=21, ny=15)
            speeds.append(torch.hypot(wx, wy))
    s = torch.stack(speeds)
    assert s.max() <= 30.0 + 1e-4
    assert (s.amax((-1, -2)) - s.amin((-1, -2))).max() > 0.1  # gusts: not uniform in space


def test_wind_speed_is_clipped_to_max():
    env = make_env(agents=3, clusters=2, wind={"mode": "gusty", "max": 30})
    env.reset()
    env.wind.mean[:] = torch.tensor([25.0, 0.0])
    env.wind.amp[:] = 0.0
    env.wind.amp[:, 0] = torch.tensor([20.0, 0.0])  # one mode of 20 m/s along x: up to 45 m/s unclipped
    wx, wy = wind_grid(env, 0, 0.0, nx=41, ny=31)
    s = torch.hypot(wx, wy)
    assert s.max() <= 30.0 + 1e-4 and s.max() >= 30.0 - 1e-3  # clipped, and the clip is reached
    assert s.min() == pytest.approx(5.0, abs=0.5)  # 25 - 20 where the mode is at its trough


def _gust_reference(env, x0, y0, phi_of_t, t_end, h=0.1):
    """float64 RK4 with a small step of Eq. 1 in the documented gust field
    w = mean + sum_m A_m cos(k_m . p - omega_m t + psi_m), clipped to wind.max."""
    W = {k: v.double() for k, v in env.wind.params().items()}
    wmax = env.wind_cfg.max

    def wind(x, y, t):
        ph = (
            W["k"][:, None, :, 0] * x[..., None]
            + W["k"][:, None, :, 1] * y[..., None]
            - W["omega"][:, None, :] * t
            + W["psi"][:, None, :]
        )
        wx = W["mean"][:, None, 0] + (W["amp"][:, None, :, 0] * torch.cos(ph)).sum(-1)
        wy = W["mean"][:, None, 1] + (W["amp"][:, None, :, 1] * torch.cos(ph)).sum(-1)
        sc = (wmax / torch.hypot(wx, wy).clamp_min(1e-9)).clamp(max=1.0)
        return wx * sc, wy * sc

    def f(x, y, t):
        wx, wy = wind(x, y, t)
        p = phi_of_t(t)
        return V_XY * torch.cos(p) + wx, V_XY * torch.sin(p) + wy

    x, y, t = x0.clone(), y0.clone(), 0.0
    for _ in range(int(round(t_end / h))):
        k1 = f(x, y, t)
        k2 = f(x + h / 2 * k1[0], y + h / 2 * k1[1], t + h / 2)
        k3 = f(x + h / 2 * k2[0], y + h / 2 * k2[1], t + h / 2)
        k4 = f(x + h * k3[0], y + h * k3[1], t + h)
        x = x + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        y = y + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        t += h
    return x, y


@pytest.mark.parametrize("u", [0.0, 1.0])
def test_gusty_flight_matches_a_fine_reference_integration(u):
    env = make_env(agents=3, clusters=3, wind={"mode": "gusty", "max": 30}, seed=4)
    td = env.reset()
    x0, y0, phi0 = env.x.double(), env.y.double(), env.phi.double()
    t_s = R_MAX / 0.02

    def phi_of_t(t):  # closed-form heading under constant action u from rest
        return phi0 + u * (0.01 * t * t if t <= t_s else 0.01 * t_s**2 + R_MAX * (t - t_s))

    for _ in range(T_STEPS):
        _, td = act(env, td, u)
    x, y = _gust_reference(env, x0, y0, phi_of_t, T_STEPS * DT)
    torch.testing.assert_close(env.x.double(), x, rtol=0, atol=1.0)
    torch.testing.assert_close(env.y.double(), y, rtol=0, atol=1.0)
    # and the wind did move them: the calm straight/turning path is far off somewhere
    calm = make_env(agents=3, clusters=3, seed=4)
    scn = env.sample_scenario()  # any scenario dict; overwrite with this episode's start
    scn.update(x0=x0.float(), y0=y0.float(), phi0=phi0.float(), wind_mean=torch.zeros(3, 2))
    td_c = calm.load_scenario(scn)
    for _ in range(T_STEPS):
        _, td_c = act(calm, td_c, u)
    assert (torch.hypot(env.x - calm.x, env.y - calm.y)).max() > 100.0


def test_sample_scenario_does_not_touch_the_running_episode():
    """Drawing a scenario (e.g. for another env) must not change this env's wind or state."""
    wind = {"mode": "gusty", "max": 30}
    a, b = make_env(agents=3, clusters=2, wind=wind, seed=5), make_env(agents=3, clusters=2, wind=wind, seed=5)
    td_a, td_b = a.reset(), b.reset()
    params = {k: v.clone() for k, v in a.wind.params().items()}
    a.sample_scenario()
    for k, v in a.wind.params().items():
        assert torch.equal(v, params[k]), k
    acts = action_stream(5, 2, 3)
    oa, ra, xa, ya = run_episode(a, td_a, acts)
    ob, rb, xb, yb = run_episode(b, td_b, acts)
    assert torch.equal(oa, ob) and torch.equal(ra, rb) and torch.equal(xa, xb)


# ------------------------------------------------------------------------------ 4. episode length, done
@pytest.mark.parametrize("env_kw,steps", [({}, 50), ({"z0": 9000.0, "v_z": 100.0, "dt": 3.0}, 30)])
def test_episode_ends_exactly_at_t_f(env_kw, steps):
    env = make_env(agents=3, clusters=2, **env_kw)
    z0, vz, dt = env_kw.get("z0", Z0), env_kw.get("v_z", V_Z), env_kw.get("dt", DT)
    assert env.max_steps == steps
    td = env.reset()
    assert not td["done"].any() and not td["agents", "done"].any() and not td["agents", "terminated"].any()
    z_prev = env.z.clone()
    assert torch.all(z_prev == z0)
    for k in range(1, steps + 1):
        nxt, td = act(env, td, 0.0)
        flags = [nxt["done"], nxt["terminated"], nxt["agents", "done"], nxt["agents", "terminated"]]
        assert nxt["done"].shape == (2, 1) and nxt["agents", "done"].shape == (2, 3, 1)
        torch.testing.assert_close(z_prev - env.z, torch.full_like(env.z, vz * dt), rtol=0, atol=1e-3)
        z_prev = env.z.clone()
        if k < steps:
            assert not any(f.any() for f in flags), f"done before t_f at step {k}"
            assert torch.all(env.z > 0)
            assert torch.all(info(nxt, "r_f") == 0)
        else:
            assert all(f.all() for f in flags), "not done at t_f"
            assert torch.all(env.z == 0)
            assert torch.all(env.t.double() * dt == z0 / vz)


def test_rollout_stops_at_t_f():
    env = make_env(agents=3, clusters=2)
    ro = env.rollout(1000, break_when_any_done=True)
    assert ro.shape == (2, T_STEPS)
    assert ro["next", "done"][:, -1].all() and not ro["next", "done"][:, :-1].any()


# ------------------------------------------------------------------------ 5. control and yaw-rate bounds
def test_yaw_at_closed_form_by_hand():
    t = lambda *v: torch.tensor(v, dtype=torch.float64)  # noqa: E731
    # no saturation: r = r0 + u tau, phi = phi0 + r0 tau + u tau^2 / 2
    phi, r = dynamics.yaw_at(t(0.1), t(0.01), t(0.01), 1.0, 0.04)
    torch.testing.assert_close(phi, t(0.115))
    torch.testing.assert_close(r, t(0.02))
    # u = 0: straight-rate turn
    phi, r = dynamics.yaw_at(t(0.0), t(0.02), t(0.0), 3.0, 0.04)
    torch.testing.assert_close(phi, t(0.06))
    torch.testing.assert_close(r, t(0.02))
    # saturates mid-step at t_s = 0.04 / 0.05 = 0.8 s: 0.5*0.05*0.8^2 + 0.04*1.2 = 0.016 + 0.048
    phi, r = dynamics.yaw_at(t(0.0), t(0.0), t(0.05), 2.0, 0.04)
    torch.testing.assert_close(phi, t(0.064))
    torch.testing.assert_close(r, t(0.04))
    # negative u from r0 = 0.03: t_s = (-0.04 - 0.03)/(-0.05) = 1.4 s:
    # 0.03*1.4 - 0.5*0.05*1.96 - 0.04*0.6 = 0.042 - 0.049 - 0.024
    phi, r = dynamics.yaw_at(t(0.0), t(0.03), t(-0.05), 2.0, 0.04)
    torch.testing.assert_close(phi, t(-0.031))
    torch.testing.assert_close(r, t(-0.04))
    # already at the bound and pushed further: the rate stays, the heading is linear
    phi, r = dynamics.yaw_at(t(1.0), t(0.04), t(0.05), 2.5, 0.04)
    torch.testing.assert_close(phi, t(1.1))
    torch.testing.assert_close(r, t(0.04))
    # batched, float32
    phi, r = dynamics.yaw_at(
        torch.zeros(2, 2), torch.zeros(2, 2), torch.tensor([[0.05, -0.05], [0.0, 0.01]]), 2.0, 0.04
    )
    torch.testing.assert_close(phi, torch.tensor([[0.064, -0.064], [0.0, 0.02]]))
    torch.testing.assert_close(r, torch.tensor([[0.04, -0.04], [0.0, 0.02]]))


def test_wrap_angle_by_hand():
    a = torch.tensor(
        [0.0, math.pi / 2, 3 * math.pi / 2, -3 * math.pi / 2, 5 * math.pi, 2 * math.pi + 0.1], dtype=torch.float64
    )
    want = torch.tensor([0.0, math.pi / 2, -math.pi / 2, math.pi / 2, math.pi, 0.1], dtype=torch.float64)
    torch.testing.assert_close(dynamics.wrap_angle(a), want)


def test_extreme_actions_are_clamped():
    for sign in (1.0, -1.0):
        big, unit = make_env(agents=3, clusters=2), make_env(agents=3, clusters=2)
        scn = big.sample_scenario()
        td_b, td_u = big.load_scenario(scn), unit.load_scenario(scn)
        for _ in range(5):
            nb, td_b = act(big, td_b, sign * 1e6)
            nu, td_u = act(unit, td_u, sign * 1.0)
            for name in ("x", "y", "phi", "r"):
                assert torch.equal(getattr(big, name), getattr(unit, name)), name
            assert torch.equal(nb["agents", "observation"], nu["agents", "observation"])
            assert torch.equal(nb["agents", "reward"], nu["agents", "reward"])
        # r_u = 1 - |1| - |1 - 1| = 0 once the (clamped) action is held
        torch.testing.assert_close(info(nb, "r_u"), torch.zeros(2, 3))


def test_yaw_rate_never_exceeds_r_max():
    env = make_env(agents=4, clusters=3, u_max=0.5)
    assert env.r_max == pytest.approx(R_MAX, rel=1e-12)
    assert env.r_max == pytest.approx(0.0432646323529, rel=1e-9)
    assert env.cfg.turn_radius == pytest.approx(V_XY / R_MAX, rel=1e-12)
    td = env.reset()
    g = torch.Generator().manual_seed(7)
    for _ in range(env.max_steps):
        a = torch.where(torch.rand(3, 4, generator=g) < 0.5, -1e6, 1e6)
        _, td = act(env, td, a)
        assert env.r.abs().max() <= env.r_max * (1 + 1e-6)
        assert torch.isfinite(env.x).all() and torch.isfinite(env.phi).all()


def _heading_closed_form(t, u, r_max):
    """rad, heading change after t s of constant yaw acceleration u from rest: parabola, then line."""
    t_s = r_max / u
    return 0.5 * u * t * t if t <= t_s else 0.5 * u * t_s * t_s + r_max * (t - t_s)


@pytest.mark.parametrize("u_max", [0.02, 0.05])
def test_full_yaw_from_rest_matches_closed_form(u_max):
    env = make_env(agents=3, clusters=2, u_max=u_max)
    td = env.reset()
    phi0 = env.phi.double()
    nxt, td = act(env, td, 1.0)
    # after one step: r = min(u_max dt, r_max)
    r1 = min(u_max * DT, R_MAX)
    torch.testing.assert_close(env.r.double(), torch.full((2, 3), r1, dtype=torch.float64), rtol=0, atol=1e-7)
    if u_max == 0.02:
        assert r1 == pytest.approx(0.04)  # below r_max = 0.04326: still accelerating
        torch.testing.assert_close(
            wrapped(env.phi.double() - phi0), torch.full((2, 3), 0.04, dtype=torch.float64), rtol=0, atol=2e-6
        )  # 0.5 * 0.02 * 2^2
    else:
        assert r1 == pytest.approx(R_MAX)  # saturates after 0.865 s, mid-step
        torch.testing.assert_close(
            wrapped(env.phi.double() - phi0),
            torch.full((2, 3), 0.06781098057953071, dtype=torch.float64),
            rtol=0,
            atol=2e-6,
        )
    for k in range(2, env.max_steps + 1):
        nxt, td = act(env, td, 1.0)
        expect = torch.full((2, 3), _heading_closed_form(k * DT, u_max, R_MAX), dtype=torch.float64)
        torch.testing.assert_close(
            wrapped(env.phi.double() - phi0 - expect), torch.zeros_like(expect), rtol=0, atol=2e-5
        )
        torch.testing.assert_close(env.r.double(), torch.full_like(expect, R_MAX), rtol=0, atol=1e-7)
        if k == 2 and u_max == 0.02:
            # saturates at t_s = 2.1632 s, inside the second step: r_max (4 - t_s / 2)
            torch.testing.assert_close(
                env.phi.double() - phi0, torch.full_like(expect, 0.1262628190958856), rtol=0, atol=2e-6
            )
        # the heading observation follows the state
        assert torch.equal(env.layout.get(nxt["agents", "observation"], "heading_cos_sin")[..., 0], torch.cos(env.phi))


def test_turning_position_matches_quadrature():
    """Position during a turn that saturates mid-step against a fine Simpson quadrature of Eq. 1."""
    env = make_env(agents=2, clusters=1, neighbors=1)
    td = env.reset()
    x0, y0, phi0 = env.x.double(), env.y.double(), env.phi.double()
    steps = 10
    for _ in range(steps):
        _, td = act(env, td, 1.0)
    n = 20000  # Simpson panels over 20 s
    ts = torch.linspace(0.0, steps * DT, n + 1, dtype=torch.float64)
    t_s = R_MAX / 0.02
    dphi = torch.where(ts <= t_s, 0.5 * 0.02 * ts**2, 0.5 * 0.02 * t_s**2 + R_MAX * (ts - t_s))
    w = torch.ones(n + 1, dtype=torch.float64)
    w[1:-1:2], w[2:-1:2] = 4.0, 2.0
    h = steps * DT / n
    phi = phi0.unsqueeze(-1) + dphi
    x = x0 + h / 3 * (w * V_XY * torch.cos(phi)).sum(-1)
    y = y0 + h / 3 * (w * V_XY * torch.sin(phi)).sum(-1)
    torch.testing.assert_close(env.x.double(), x, rtol=0, atol=0.5)
    torch.testing.assert_close(env.y.double(), y, rtol=0, atol=0.5)


def test_steady_turn_is_a_circle_of_radius_v_over_r_max():
    env = make_env(agents=2, clusters=1, neighbors=1)
    td = env.reset()
    env.r[:] = -env.r_max  # already in a full right turn; action -1 keeps it there
    x0, y0, phi0 = env.x.double(), env.y.double(), env.phi.double()
    R = V_XY / R_MAX  # 15717 m
    for k in range(1, 16):
        _, td = act(env, td, -1.0)
        t = k * DT
        phi = phi0 - R_MAX * t
        torch.testing.assert_close(env.x.double(), x0 - R * (torch.sin(phi) - torch.sin(phi0)), rtol=0, atol=0.5)
        torch.testing.assert_close(env.y.double(), y0 + R * (torch.cos(phi) - torch.cos(phi0)), rtol=0, atol=0.5)


# -------------------------------------------------------------------------------------- 6. reward terms
def test_reward_functions_by_hand():
    cfg = RewardConfig(**PAPER_REWARD)
    f = lambda *v: torch.tensor(v)  # noqa: E731
    # Eq. 4: a 3-4-5 triangle in m gives 5 km
    torch.testing.assert_close(reward.horizontal_distance_km(f(1000.0), f(2000.0), f(4000.0), f(6000.0)), f(5.0))
    # Eq. 5: 3000 m / 150 m/s * 680 m/s = 13.6 km of path left, 12 km to go
    torch.testing.assert_close(reward.path_error_km(f(3000.0), f(12.0), 680.0, 150.0), f(1.6))
    torch.testing.assert_close(reward.path_error_km(f(3000.0), f(15.0), 680.0, 150.0), f(1.4))
    # Eq. 6: bonus 2 only when both d and d' are below 1 km; else 0.1 (d' - d)
    r_d = reward.path_reward(f(0.5, 0.5, 1.5, 0.99, 1.0, 3.0), f(0.9, 1.2, 0.5, 0.98, 0.5, 3.5), cfg)
    torch.testing.assert_close(r_d, f(2.0, 0.07, -0.1, 2.0, -0.05, 0.05))
    # with the progress term paid inside the window too (gain 1 per km): 2 + (d' - d) there
    cfg_in = RewardConfig(**(PAPER_REWARD | {"shaping_inside_window": True, "d_gain": 1.0}))
    r_in = reward.path_reward(f(0.5, 0.5, 1.5, 0.2), f(0.9, 1.2, 0.5, 0.1), cfg_in)
    torch.testing.assert_close(r_in, f(2.4, 0.7, -1.0, 1.9))
    # Eq. 7
    r_u = reward.control_reward(f(0.5, -0.2, 1.0, -1.0, 0.0), f(-0.25, -0.2, 1.0, 1.0, 0.0))
    torch.testing.assert_close(r_u, f(-0.25, 0.8, 0.0, -2.0, 1.0))
    # Eq. 10: K - D_f for D_f <= 5 km (boundary included), M beyond
    torch.testing.assert_close(reward.terminal_reward(f(0.0, 3.0, 5.0, 5.5), cfg), f(10.0, 7.0, 5.0, -10.0))
    cfg2 = RewardConfig(K=20.0, M=-7.0, hit_km=3.0, terminal_gain=2.0)
    torch.testing.assert_close(reward.terminal_reward(f(0.5, 2.0, 3.0, 3.01), cfg2), f(19.0, 16.0, 14.0, -7.0))
    # r_a: once per aircraft and step, for a collision or leaving the space (or both)
    torch.testing.assert_close(
        reward.safety_penalty(f(True, False, True, False), f(False, False, True, True), cfg), f(-2.0, 0.0, -2.0, -2.0)
    )


def test_the_default_reward_falls_with_the_miss_and_its_progress_terms_telescope():
    """The recipe's reward (RewardConfig()): Eq. 10 never pays more for a larger miss, and any miss beyond hit_km
    pays less than the worst hit; Eq. 6 paid inside the window too, the progress terms of a whole path sum to
    d_gain (d_0 - D_f) plus the bonus for each step that starts and ends inside the window, whatever the path."""
    cfg = RewardConfig()
    d = torch.linspace(0.0, 3 * cfg.hit_km, 3001)
    r = reward.terminal_reward(d, cfg)
    assert bool((r[1:] <= r[:-1]).all()) and float(r[d > cfg.hit_km].max()) < float(r[d <= cfg.hit_km].min())
    path = torch.rand(200, generator=torch.Generator().manual_seed(0)) * 3.0  # km, any path error, steps 1..199
    paid = reward.path_reward(path[1:], path[:-1], cfg).sum()
    inside = int(((path[1:] < cfg.d_window_km) & (path[:-1] < cfg.d_window_km)).sum())  # both ends of the step
    expected = cfg.d_gain * (path[0] - path[-1]) + cfg.d_bonus * inside
    torch.testing.assert_close(paid, expected, rtol=1e-5, atol=1e-4)


REWARD_CFG = {"K1": 1.5, "K2": 0.2, "K": 10.0, "r_a": -2.0, **PAPER_REWARD}


def _reward_env():
    # u_max tiny: the actions are scored by Eq. 7 but barely turn the aircraft (1e-9 rad), so the
    # positions after a step are known by hand; phi = 0: each step moves x by 680 * 2 = 1360 m
    env = make_env(agents=4, clusters=1, reward_cfg=REWARD_CFG, u_max=1e-9)
    td = env.reset()
    env.phi.zero_()
    env.r.zero_()
    env.x[:] = 20000.0 - 1360.0
    env.y[0] = torch.tensor([30000.0, 40000.0, 50000.0, 60000.0])
    return env, td


def test_step_reward_terms_by_hand():
    env, td = _reward_env()
    env.t[:] = 10  # after the step: z = 15000 - 11 * 300 = 11700 m, path left 11700/150*680 = 53.04 km
    env.xf[0] = 20000.0 + 1000.0 * torch.tensor([53.5, 50.04, 53.54, 54.54])  # D after the step, km
    env.yf[0] = env.y[0]
    env.d_prev[0] = torch.tensor([0.8, 3.5, 1.2, 0.5])
    env.a_prev[0] = torch.tensor([-0.25, -0.2, 1.0, 1.0])
    nxt, _ = act(env, td, torch.tensor([[0.5, -0.2, 1.0, -1.0]]))
    assert torch.all(env.z == 11700.0)
    torch.testing.assert_close(env.x, torch.full((1, 4), 20000.0), rtol=0, atol=1e-3)
    torch.testing.assert_close(info(nxt, "distance_km"), torch.tensor([[53.5, 50.04, 53.54, 54.54]]), rtol=0, atol=1e-4)
    torch.testing.assert_close(info(nxt, "path_error_km"), torch.tensor([[0.46, 3.0, 0.5, 1.5]]), rtol=0, atol=1e-4)
    # Eq. 6: both below 1 km -> 2; 0.1*(3.5-3.0); 0.1*(1.2-0.5); 0.1*(0.5-1.5)
    torch.testing.assert_close(info(nxt, "r_d"), torch.tensor([[2.0, 0.05, 0.07, -0.1]]), rtol=0, atol=1e-5)
    # Eq. 7: 1-0.5-0.75; 1-0.2-0; 1-1-0; 1-1-2
    torch.testing.assert_close(info(nxt, "r_u"), torch.tensor([[-0.25, 0.8, 0.0, -2.0]]), rtol=0, atol=1e-6)
    assert torch.all(info(nxt, "r_f") == 0) and torch.all(info(nxt, "r_a") == 0)
    # Eq. 8: 1.5 r_d + 0.2 r_u: 3 - 0.05; 0.075 + 0.16; 0.105 + 0; -0.15 - 0.4
    torch.testing.assert_close(
        nxt["agents", "reward"].squeeze(-1), torch.tensor([[2.95, 0.235, 0.105, -0.55]]), rtol=0, atol=1e-5
    )
    assert not nxt["done"].any()
    # the step updates d' and a' for the next step
    torch.testing.assert_close(env.d_prev, torch.tensor([[0.46, 3.0, 0.5, 1.5]]), rtol=0, atol=1e-4)
    torch.testing.assert_close(env.a_prev, torch.tensor([[0.5, -0.2, 1.0, -1.0]]))


def test_terminal_reward_terms_by_hand():
    env, td = _reward_env()
    env.t[:] = T_STEPS - 1  # the last decision: z = 0 after it, so d = D_f
    env.xf[0] = 20000.0 + 1000.0 * torch.tensor([3.0, 6.0, 0.5, 4.2])  # D_f, km
    env.yf[0] = env.y[0]
    env.d_prev[0] = torch.tensor([4.0, 5.0, 0.9, 4.2])
    env.a_prev.zero_()
    nxt, _ = act(env, td, 0.0)
    assert nxt["done"].all() and nxt["agents", "done"].all() and torch.all(env.z == 0)
    torch.testing.assert_close(info(nxt, "distance_km"), torch.tensor([[3.0, 6.0, 0.5, 4.2]]), rtol=0, atol=1e-4)
    # Eq. 10: K - D_f = 10 - 3; miss (6 > 5) -> M; 10 - 0.5; 10 - 4.2
    torch.testing.assert_close(info(nxt, "r_f"), torch.tensor([[7.0, -10.0, 9.5, 5.8]]), rtol=0, atol=1e-4)
    # Eq. 6: 0.1*(4-3); 0.1*(5-6); both < 1 -> 2; 0.1*(4.2-4.2)
    torch.testing.assert_close(info(nxt, "r_d"), torch.tensor([[0.1, -0.1, 2.0, 0.0]]), rtol=0, atol=1e-5)
    torch.testing.assert_close(info(nxt, "r_u"), torch.ones(1, 4))
    # 1.5 r_d + 0.2 * 1 + r_f: 0.15+0.2+7; -0.15+0.2-10; 3+0.2+9.5; 0+0.2+5.8
    torch.testing.assert_close(
        nxt["agents", "reward"].squeeze(-1), torch.tensor([[7.35, -9.95, 12.7, 6.0]]), rtol=0, atol=1e-4
    )


def test_info_carries_exactly_the_documented_terms():
    """The safety shaping r_s is gone: the info holds the four reward terms and the episode metrics, and
    the reward is K1 r_d + K2 r_u + r_f + r_a exactly."""
    env = make_env(agents=3, clusters=2, reward_cfg={"K1": 1.5, "K2": 0.2})
    nxt, _ = act(env, env.reset(), torch.tensor([[0.5, -0.2, 1.0], [0.0, 0.3, -1.0]]))
    keys = set(nxt["agents", "info"].keys())
    assert keys == {
        "r_d",
        "r_u",
        "r_f",
        "r_a",
        "distance_km",
        "path_error_km",
        "min_separation_km",
        "collisions",
        "collided",
        "out_of_area",
        "lost",
    }
    want = 1.5 * info(nxt, "r_d") + 0.2 * info(nxt, "r_u") + info(nxt, "r_f") + info(nxt, "r_a")
    torch.testing.assert_close(nxt["agents", "reward"].squeeze(-1), want)


# ------------------------------------------------------------------------- 7. collisions, leaving the area
def test_collision_penalty_fires_and_is_recorded():
    env = make_env(agents=3, clusters=1, reward_cfg={"r_a": -3.5})
    td = env.reset()
    env.phi.zero_()
    env.r.zero_()
    env.x[:] = 20000.0
    env.y[0] = torch.tensor([30000.0, 30300.0, 29700.0])  # 0-1 and 0-2 at 300 m < 500 m; 1-2 at 600 m
    assert env.cfg.collision_radius == 500.0
    nxt, td = act(env, td, 0.0)  # parallel headings: the spacing is kept
    torch.testing.assert_close(info(nxt, "r_a"), torch.tensor([[-3.5, -3.5, -3.5]]))
    torch.testing.assert_close(info(nxt, "collided"), torch.ones(1, 3))
    torch.testing.assert_close(info(nxt, "collisions"), torch.tensor([[2.0, 1.0, 1.0]]))
    torch.testing.assert_close(info(nxt, "min_separation_km"), torch.tensor([[0.3, 0.3, 0.3]]), rtol=0, atol=1e-4)
    rc = env.reward_cfg
    torch.testing.assert_close(
        nxt["agents", "reward"].squeeze(-1), rc.K1 * info(nxt, "r_d") + rc.K2 * 1.0 + info(nxt, "r_f") - 3.5
    )
    # move aircraft 2 away: only 0 and 1 still collide now; the episode flags stay set
    env.y[0, 2] = 60000.0
    nxt, td = act(env, td, 0.0)
    torch.testing.assert_close(info(nxt, "r_a"), torch.tensor([[-3.5, -3.5, 0.0]]))
    torch.testing.assert_close(info(nxt, "collided"), torch.ones(1, 3))
    torch.testing.assert_close(info(nxt, "collisions"), torch.tensor([[2.0, 1.0, 1.0]]))
    # all apart: no penalty
    env.y[0, 1] = 45000.0
    nxt, td = act(env, td, 0.0)
    assert torch.all(info(nxt, "r_a") == 0)
    assert torch.all(info(nxt, "out_of_area") == 0)


def _head_on_step(offset_m: float):
    """Two aircraft nose to nose 1.36 km apart along x, `offset_m` apart laterally, one 2 s step."""
    env = make_env(agents=2, clusters=1, reward_cfg={"r_a": -3.5})
    td = env.reset()
    env.r.zero_()
    env.x[0] = torch.tensor([20000.0, 21360.0])
    env.y[0] = torch.tensor([30000.0, 30000.0 + offset_m])
    env.phi[0] = torch.tensor([0.0, math.pi])
    nxt, _ = act(env, td, 0.0)
    return env, nxt


def test_collision_between_decision_instants_is_caught():
    """Head-on at Mach 2 the pair closes 2.72 km in one 2 s step: starting 1.36 km apart along x with a
    300 m lateral offset, the two swap places within the step, so both instants are 1.39 km apart;
    the closest approach, 300 m at t = 1 s, is inside the 500 m radius and must count."""
    env, nxt = _head_on_step(300.0)
    torch.testing.assert_close(env.x[0], torch.tensor([21360.0, 20000.0]), rtol=0, atol=0.05)  # swapped
    torch.testing.assert_close(info(nxt, "collided"), torch.ones(1, 2))
    torch.testing.assert_close(info(nxt, "r_a"), torch.tensor([[-3.5, -3.5]]))
    torch.testing.assert_close(info(nxt, "min_separation_km"), torch.tensor([[0.3, 0.3]]), rtol=0, atol=1e-3)
    # the same geometry with a 700 m offset passes clear: no collision, closest approach 0.7 km
    _, nxt = _head_on_step(700.0)
    assert torch.all(info(nxt, "collided") == 0) and torch.all(info(nxt, "r_a") == 0)
    torch.testing.assert_close(info(nxt, "min_separation_km"), torch.tensor([[0.7, 0.7]]), rtol=0, atol=1e-3)


def test_no_collision_at_a_normal_launch():
    env = make_env(agents=12, clusters=2)
    td = env.reset()
    # launch points are at least env.min_start_separation = 3 km apart: the running minimum at launch is
    # each aircraft's distance to its nearest other one
    x, y = env.x.double(), env.y.double()
    d = torch.hypot(x[:, :, None] - x[:, None, :], y[:, :, None] - y[:, None, :])
    nearest = d.masked_fill(torch.eye(12, dtype=torch.bool), float("inf")).amin(-1) / 1000.0
    torch.testing.assert_close(info(td, "min_separation_km").double(), nearest, rtol=1e-5, atol=1e-4)
    assert torch.all(nearest >= 3.0 - 1e-4)
    assert torch.all(td["agents", "info", "collided"] == 0) and torch.all(td["agents", "info", "r_a"] == 0)


@pytest.mark.parametrize(
    "x,y,phi",
    [
        (104000.0, 40000.0, 0.0),  # east edge: x = 105360 > 105 km
        (1000.0, 40000.0, math.pi),  # west: x < 0
        (50000.0, 500.0, -math.pi / 2),  # south: y < 0
        (50000.0, 74500.0, math.pi / 2),
    ],
)  # north: y > 75 km
def test_out_of_area_penalty(x, y, phi):
    env = make_env(agents=2, clusters=1, reward_cfg={"r_a": -3.5})
    td = env.reset()
    env.r.zero_()
    env.x[0] = torch.tensor([x, 50000.0])
    env.y[0] = torch.tensor([y, 20000.0])
    env.phi[0] = torch.tensor([phi, 0.0])
    nxt, td = act(env, td, 0.0)
    torch.testing.assert_close(info(nxt, "r_a"), torch.tensor([[-3.5, 0.0]]))
    torch.testing.assert_close(info(nxt, "out_of_area"), torch.tensor([[1.0, 0.0]]))
    assert torch.all(info(nxt, "collided") == 0)


def test_collision_and_leaving_together_is_one_penalty():
    env = make_env(agents=2, clusters=1, reward_cfg={"r_a": -3.5})
    td = env.reset()
    env.phi.zero_()
    env.r.zero_()
    env.x[:] = 104000.0
    env.y[0] = torch.tensor([40000.0, 40200.0])
    nxt, _ = act(env, td, 0.0)
    torch.testing.assert_close(info(nxt, "r_a"), torch.tensor([[-3.5, -3.5]]))
    assert torch.all(info(nxt, "out_of_area") == 1) and torch.all(info(nxt, "collided") == 1)


# ------------------------------------------------------------------------------------ 8. partial reset
STATE = ("x", "y", "z", "phi", "r", "xf", "yf", "t", "a_prev", "d_prev")


@pytest.mark.parametrize("nested", [False, True])
def test_partial_reset_touches_only_the_reset_clusters(nested):
    wind = {"mode": "gusty", "max": 30}
    env, ref = make_env(agents=3, clusters=4, wind=wind, seed=1), make_env(agents=3, clusters=4, wind=wind, seed=1)
    td, td_ref = env.reset(), ref.reset()
    acts = action_stream(8, 4, 3, seed=9)
    for a in acts[:5]:
        _, td = act(env, td, a)
        _, td_ref = act(ref, td_ref, a)
    before = {k: getattr(env, k).clone() for k in STATE}
    wind_before = {k: v.clone() for k, v in env.wind.params().items()}
    obs_before = td["agents", "observation"].clone()
    keep = torch.tensor([False, True, False, True])
    td_in = td.clone()
    if nested:
        td_in.set(("agents", "_reset"), (~keep).view(4, 1, 1).expand(4, 3, 1).clone())
    else:
        td_in.set("_reset", (~keep).unsqueeze(-1))
    out = env.reset(td_in)
    for k in STATE:
        assert torch.equal(getattr(env, k)[keep], before[k][keep]), k
    for k, v in env.wind.params().items():
        assert torch.equal(v[keep], wind_before[k][keep]), k
    assert torch.equal(out["agents", "observation"][keep], obs_before[keep])
    # the reset clusters start afresh
    assert torch.all(env.t[~keep] == 0) and torch.all(env.t[keep] == 5)
    assert torch.all(env.z[~keep] == Z0) and torch.all(env.r[~keep] == 0) and torch.all(env.a_prev[~keep] == 0)
    assert not torch.equal(env.x[~keep], before["x"][~keep])
    assert not (out["agents", "observation"][~keep] == obs_before[~keep]).all()
    # the reset observation of the reset clusters is their fresh launch: altitude feature z0 / z0 = 1
    torch.testing.assert_close(
        env.layout.get(out["agents", "observation"][~keep], "position_xyz")[..., 2], torch.ones(2, 3)
    )
    assert not out["done"].any()
    # and the kept clusters go on exactly as the never-reset reference
    for a in acts[5:]:
        nxt, td = act(env, out, a)
        nxt_ref, td_ref = act(ref, td_ref, a)
        out = td
        assert torch.equal(env.x[keep], ref.x[keep]) and torch.equal(env.y[keep], ref.y[keep])
        assert torch.equal(nxt["agents", "observation"][keep], nxt_ref["agents", "observation"][keep])
        assert torch.equal(nxt["agents", "reward"][keep], nxt_ref["agents", "reward"][keep])


def test_auto_reset_in_rollout_restarts_done_clusters():
    env = make_env(agents=3, clusters=2)
    ro = env.rollout(T_STEPS + 3, break_when_any_done=False)
    assert ro.shape == (2, T_STEPS + 3)
    assert ro["next", "done"][:, T_STEPS - 1].all()
    assert not ro["next", "done"][:, T_STEPS:].any()
    # the step after the reset starts from altitude z0: observation z/z0 feature is (z0 - 300)/z0
    z_feat = env.layout.get(ro["next", "agents", "observation"][:, T_STEPS], "position_xyz")[..., 2]
    torch.testing.assert_close(z_feat, torch.full_like(z_feat, 14700.0 / 15000.0))


# ------------------------------------------------------------------------------------- 9. determinism
def _seeded_rollout(env, seed, acts):
    env.set_seed(seed)
    td = env.reset()
    o0 = td["agents", "observation"].clone()
    obs, rew, xs, ys = run_episode(env, td, acts)
    return torch.cat([o0.unsqueeze(0), obs]), rew, xs, ys


@pytest.mark.parametrize("mode", ["constant", "gusty"])
def test_same_seed_same_rollout(mode):
    wind = {"mode": mode, "max": 30}
    acts = action_stream(T_STEPS, 2, 3, seed=4)
    env = make_env(agents=3, clusters=2, wind=wind)
    a = _seeded_rollout(env, 11, acts)
    b = _seeded_rollout(env, 11, acts)  # same env, re-seeded
    c = _seeded_rollout(make_env(agents=3, clusters=2, wind=wind, seed=99), 11, acts)  # another env
    for u, v, w in zip(a, b, c):
        assert torch.equal(u, v) and torch.equal(u, w)
    d = _seeded_rollout(env, 12, acts)
    assert not torch.equal(a[0][0], d[0][0])
    assert not torch.equal(a[1], d[1])
    # the constructor seed is the same seed as set_seed
    e = make_env(agents=3, clusters=2, wind=wind, seed=11)
    assert torch.equal(e.reset()["agents", "observation"], a[0][0])


# ------------------------------------------------------------------------------- 10. batch == one by one
@pytest.mark.parametrize("mode", ["constant", "gusty"])
def test_batched_clusters_equal_clusters_one_by_one(mode):
    wind = {"mode": mode, "max": 30}
    B, N = 4, 3
    env = make_env(agents=N, clusters=B, wind=wind, seed=2)
    scn = env.sample_scenario()
    acts = action_stream(T_STEPS, B, N, seed=5)
    obs, rew, xs, ys = run_episode(env, env.load_scenario(scn), acts)
    for b in range(B):
        one = make_env(agents=N, clusters=1, wind=wind, seed=77)
        td = one.load_scenario({k: v[b : b + 1] for k, v in scn.items()})
        o1, r1, x1, y1 = run_episode(one, td, acts[:, b : b + 1])
        torch.testing.assert_close(x1[:, 0], xs[:, b], rtol=1e-6, atol=0.05)
        torch.testing.assert_close(y1[:, 0], ys[:, b], rtol=1e-6, atol=0.05)
        torch.testing.assert_close(o1[:, 0], obs[:, b], rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(r1[:, 0], rew[:, b], rtol=1e-5, atol=1e-5)


@pytest.mark.slow
def test_compiled_step_equals_eager_step():
    """env.compile=true fuses the step with torch.compile: the same scenario and actions give the same
    trajectory, rewards, observations and neighbour indices as eager mode (to float32 rounding), and it
    really ran compiled: the env warns where it falls back to eager mode."""
    wind = {"mode": "gusty", "max": 30}
    B, N = 3, 4
    eager = make_env(agents=N, clusters=B, wind=wind, seed=6)
    fused = make_env(agents=N, clusters=B, wind=wind, seed=6, compile=True)
    acts = action_stream(T_STEPS, B, N, seed=8)
    scn = eager.sample_scenario()
    out = {}
    for name, env in (("eager", eager), ("fused", fused)):
        td = env.load_scenario(scn)
        rows = {"obs": [], "rew": [], "x": [], "y": [], "idx": []}
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            for a in acts:
                nxt, td = act(env, td, a)
                rows["obs"].append(nxt["agents", "observation"])
                rows["rew"].append(nxt["agents", "reward"])
                rows["idx"].append(nxt["agents", "neighbor_index"])
                rows["x"].append(env.x.clone())
                rows["y"].append(env.y.clone())
        assert not [w for w in caught if "torch.compile failed" in str(w.message)], name
        out[name] = {k: torch.stack(v) for k, v in rows.items()}
    e, c = out["eager"], out["fused"]
    torch.testing.assert_close(c["x"], e["x"], rtol=1e-6, atol=0.05)
    torch.testing.assert_close(c["y"], e["y"], rtol=1e-6, atol=0.05)
    torch.testing.assert_close(c["obs"], e["obs"], rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(c["rew"], e["rew"], rtol=1e-4, atol=1e-4)
    assert torch.equal(c["idx"], e["idx"])  # set inside the compiled step too


def test_a_failed_compile_steps_eager_with_one_warning(monkeypatch):
    """The default run's version of the compiled test above (no compiler run): where torch.compile fails, the env
    warns once and steps in eager mode, the same numbers as an env built without env.compile."""

    def broken(fn, **kw):
        def run(*args):
            raise RuntimeError("no C++ compiler")

        return run

    monkeypatch.setattr(torch, "compile", broken)
    eager = make_env(agents=3, clusters=2, seed=6)
    fused = make_env(agents=3, clusters=2, seed=6, compile=True)
    scn = eager.sample_scenario()
    tds = {"eager": eager.load_scenario(scn), "fused": fused.load_scenario(scn)}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for a in action_stream(3, 2, 3, seed=8):
            (e, tds["eager"]), (f, tds["fused"]) = act(eager, tds["eager"], a), act(fused, tds["fused"], a)
            assert torch.equal(f["agents", "observation"], e["agents", "observation"])
            assert torch.equal(f["agents", "reward"], e["agents", "reward"])
    assert len([w for w in caught if "torch.compile failed" in str(w.message)]) == 1


# ----------------------------------------------------------------------------------- 11. bad configuration
@pytest.mark.parametrize(
    "kwargs,field",
    [
        # the cluster size is the top-level `agents=` the user types
        (dict(env={"agents": 0, "neighbors": 0}), "agents=0 is invalid"),
        (dict(env={"agents": -3, "neighbors": 0}), "agents=-3 is invalid"),
        (dict(env={"v_z": 0.0}), "env.v_z"),
        (dict(env={"v_z": -150.0}), "env.v_z"),
        (dict(env={"dt": 3.0}), "env.dt"),  # 100 s is not a multiple of 3 s
        (dict(env={"agents": 1, "neighbors": 1}), "env.neighbors"),  # no other aircraft to fill a slot with
        (dict(env={"neighbors": -1}), "env.neighbors"),
        (dict(env={"agentz": 3}), "agentz"),
        (dict(wind={"max": -1}), "wind.max"),
        (dict(wind={"mode": "hurricane"}), "wind.mode"),
        (dict(reward_cfg={"r_a": 1.0}), "reward.r_a"),
        (dict(reward_cfg={"w_override": -1.0}), "reward.w_override"),
        # removed options are refused by name, never silently ignored
        (dict(env={"substeps": 4}), "substeps"),
        (dict(env={"neighbor_intent": True}), "neighbor_intent"),
        (dict(env={"shield_dc_m": 800.0}), "shield_dc_m"),
        (dict(reward_cfg={"w_conflict": 2.0}), "w_conflict"),
        # the onboard layers are no scenario fields: the env refuses them (they configure the onboard node)
        (dict(env={"switch_m": 1000.0}), "switch_m"),
        # t_f = 2 s: 1.36 km of path, less than the wind drift plus margin
        (dict(env={"z0": 300.0}), "env.min_path_frac"),
        # 30 m/s * 100 s + margin leaves [40.8, 16] km: empty
        (dict(wind={"max": 500.0}), "env.reach_margin"),
        (dict(env={"area_scale": 0.0}), "env.area_scale"),
        # targets in the far corner, more than v_xy t_f from every launch point
        (
            dict(
                env={
                    "start_x": [5000.0, 6000.0],
                    "start_y": [5000.0, 6000.0],
                    "target_x": [100000.0, 105000.0],
                    "target_y": [70000.0, 75000.0],
                }
            ),
            "env.target_x",
        ),
    ],
)
def test_bad_configuration_names_the_field(kwargs, field):
    kwargs.setdefault("env", {})
    kwargs["env"] = dict({"clusters": 1}, **kwargs["env"])
    with pytest.raises(ConfigError) as e:
        GliderClusterEnv(**kwargs)
    assert re.search(re.escape(field), str(e.value)), str(e.value)
    assert issubclass(ConfigError, ValueError)


@pytest.mark.parametrize(
    "field,value",
    [
        ("switch_m", -1.0),
        ("switch_s", 0.0),
        ("fence_m", -5.0),
        ("fence_s", 0.5),
        ("assign_every_s", 0.0),
        ("assign_switch_km", -1.0),
    ],
)
def test_bad_onboard_configuration_names_the_field(field, value):
    """The onboard layers' ranges are checked by their own node's config, with the field's onboard.* name; the
    env group has no such field."""
    with pytest.raises(ConfigError, match=re.escape(f"onboard.{field}=")):
        OnboardConfig(**{field: value}).validate()
    with pytest.raises(TypeError):
        EnvConfig(**{field: value})


def test_unreachable_geometry_says_so():
    with pytest.raises(ValueError, match="no reachable target"):
        GliderClusterEnv(env={"z0": 300.0, "clusters": 1})


def test_area_scale_stretches_the_space_across_the_flight_and_keeps_the_paths():
    """env.area_scale=2: space_y and both boxes twice as wide in y, x unchanged, half the density; every draw inside
    the stretched boxes, with path lengths in the same window and the same spacings."""
    env = make_env(agents=24, clusters=4, area_scale=2.0, seed=5)
    c = env.cfg
    assert (c.space_x, c.space_y, c.start_y, c.target_y, c.area_scale) == (
        105000.0,
        150000.0,
        [30000.0, 120000.0],
        [10000.0, 140000.0],
        1.0,
    )
    assert c.density == pytest.approx(24 / (105 * 150) * 1000) and c.laid_out() is c
    scn = env.sample_scenario()
    x0, y0, phi0, xf, yf = (scn[k].double() for k in ("x0", "y0", "phi0", "xf", "yf"))
    assert torch.all((x0 >= 5000) & (x0 <= 35000) & (y0 >= 30000) & (y0 <= 120000))
    assert torch.all((xf >= 30000) & (xf <= 100000) & (yf >= 10000) & (yf <= 140000))
    lo, hi = path_window(c, env.wind_cfg)
    L = dynamics.turn_then_straight_length(x0, y0, phi0, xf, yf, V_XY / R_MAX)
    assert torch.all(L >= lo - 1.0) and torch.all(L <= hi + 1.0)
    assert float(y0.max() - y0.min()) > 60000.0  # the launches use the stretched box, not the paper's 45 km


def test_a_cluster_too_dense_to_place_is_refused_naming_size_area_and_rules():
    with pytest.raises(ConfigError) as err:
        GliderClusterEnv(env={"agents": 60, "clusters": 2, "min_start_separation": 6000.0})
    msg = str(err.value)
    for part in ("cannot place 60 aircraft", "agents=60", "km^2", "env.min_start_separation=6000 m", "env.area_scale"):
        assert part in msg, (part, msg)


@pytest.mark.parametrize("shape", [(2, 3, 2), (2, 3), (2, 2, 1)])
def test_wrong_action_shape_is_rejected(shape):
    env = make_env(agents=3, clusters=2)
    env.reset()
    # an agents node of its own batch size, so that any shape (even a wrong agent count) gets in
    td = TensorDict({"agents": TensorDict({"action": torch.zeros(shape)}, batch_size=shape[:2])}, batch_size=[2])
    with pytest.raises(ValueError, match="action"):
        env.step(td)


# --------------------------------------------------------------------------------------- 12. observation
def test_observation_dims_by_hand():
    assert make_env(agents=12, clusters=1).obs_dim == 47  # 19 own + 5 wind cue + 5 arc + 6 per neighbour * 3
    assert make_env(agents=3, clusters=1).obs_dim == 41  # 2 neighbours
    assert make_env(agents=1, clusters=1, neighbors=0, wind_cue=False, arc_features=False).obs_dim == 19
    env = make_env(agents=4, clusters=1)
    assert env.obs_dim == sum(s for _, s in env.layout.entries) == env.layout.width
    assert env.layout.k == 3
    # the layout is a function of the scenario config alone, and its signature names it
    assert observation_layout(env.cfg).entries == env.layout.entries
    assert observation_layout(env.cfg).signature() == env.layout.signature()
    assert make_env(agents=4, clusters=1, neighbors=2).layout.signature() != env.layout.signature()
    # the datalink: 9 features for each of the N - 1 others, whatever env.neighbors
    assert datalink_layout(ScenarioConfig(agents=12)).width == 99
    assert datalink_layout(ScenarioConfig(agents=4, neighbors=1)).width == 27
    assert make_env(agents=4, clusters=1).datalink is None


@pytest.mark.parametrize("mode", ["none", "gusty"])
def test_observation_shape_and_finite_over_an_episode(mode):
    env = make_env(agents=12, clusters=2, wind={"mode": mode, "max": 30})
    td = env.reset()
    assert td["agents", "observation"].shape == (2, 12, env.obs_dim)
    assert torch.isfinite(td["agents", "observation"]).all()
    for a in action_stream(T_STEPS, 2, 12, seed=3):
        nxt, td = act(env, td, a)
        o = nxt["agents", "observation"]
        assert o.shape == (2, 12, env.obs_dim) and o.dtype == torch.float32
        assert torch.isfinite(o).all() and torch.isfinite(nxt["agents", "reward"]).all()
    assert nxt["done"].all()


def test_single_aircraft_without_neighbours_runs():
    env = make_env(agents=1, clusters=2, neighbors=0, wind={"mode": "gusty"})
    check_env_specs(env)
    td = env.reset()
    for _ in range(3):
        nxt, td = act(env, td, 0.5)
    assert torch.isfinite(nxt["agents", "observation"]).all()
    assert torch.isinf(info(nxt, "min_separation_km")).all() and torch.all(info(nxt, "r_a") == 0)


def test_observation_features_against_the_state():
    env = make_env(agents=3, clusters=2, wind={"mode": "constant", "max": 30})
    td = env.reset()
    for _ in range(3):
        nxt, td = act(env, td, 0.3)
    o = nxt["agents", "observation"]
    sl = env.layout.slices
    torch.testing.assert_close(o[..., sl["position_xyz"]][..., 2], torch.full((2, 3), 14100.0 / 15000.0))
    torch.testing.assert_close(o[..., sl["time_to_go"]][..., 0], torch.full((2, 3), 94.0 / 100.0))
    torch.testing.assert_close(o[..., sl["heading_cos_sin"]], torch.stack([env.phi.cos(), env.phi.sin()], -1))
    torch.testing.assert_close(o[..., sl["previous_action"]][..., 0], torch.full((2, 3), 0.3))
    torch.testing.assert_close(o[..., sl["yaw_rate"]][..., 0], env.r / env.r_max)
    dist = torch.hypot(env.xf.double() - env.x.double(), env.yf.double() - env.y.double())
    torch.testing.assert_close(o[..., sl["distance"]][..., 0].double(), dist / 68000.0, rtol=1e-5, atol=1e-6)
    # the wind cue is the constant wind, over 30 m/s
    cue = o[..., sl["wind_cue"]]
    torch.testing.assert_close(cue, (env.wind.mean / 30.0).unsqueeze(1).expand(2, 3, 2), rtol=1e-4, atol=1e-4)
    # neighbours, by hand for aircraft 0 of cluster 1: the two others sorted by distance
    px, py, ph = env.x[1].double(), env.y[1].double(), env.phi[1, 0].double()
    d = torch.hypot(px[1:] - px[0], py[1:] - py[0])
    order = torch.argsort(d) + 1
    torch.testing.assert_close(
        o[1, 0, sl["neighbor_distance"]].double(), d.sort().values / 20000.0, rtol=1e-5, atol=1e-6
    )
    rx, ry = px[order] - px[0], py[order] - py[0]
    body = torch.stack([torch.cos(ph) * rx + torch.sin(ph) * ry, -torch.sin(ph) * rx + torch.cos(ph) * ry], -1)
    torch.testing.assert_close(o[1, 0, sl["neighbor_rel_pos"]].double(), body.flatten() / 20000.0, rtol=1e-5, atol=1e-6)
    # relative ground velocity: the wind is uniform, so it cancels; only the headings differ
    pj = env.phi[1, order].double()
    vx, vy = V_XY * (torch.cos(pj) - torch.cos(ph)), V_XY * (torch.sin(pj) - torch.sin(ph))
    bv = torch.stack([torch.cos(ph) * vx + torch.sin(ph) * vy, -torch.sin(ph) * vx + torch.cos(ph) * vy], -1)
    torch.testing.assert_close(o[1, 0, sl["neighbor_rel_vel"]].double(), bv.flatten() / V_XY, rtol=1e-4, atol=1e-5)
    # the neighbours' own yaw rates (shared over the cluster's datalink), over the yaw-rate bound
    torch.testing.assert_close(o[1, 0, sl["neighbor_yaw_rate"]], env.r[1, order] / env.r_max)

    # the layout's decoders give the same quantities back in SI units
    st = env.layout.own_state(o)
    for k in ("x", "xf"):
        torch.testing.assert_close(st[k], getattr(env, k), rtol=0, atol=0.05)
    for k in ("y", "yf"):
        torch.testing.assert_close(st[k], getattr(env, k), rtol=0, atol=0.05)
    torch.testing.assert_close(st["phi"], env.phi, rtol=0, atol=1e-5)
    torch.testing.assert_close(st["r"], env.r, rtol=0, atol=1e-7)
    torch.testing.assert_close(st["t_go"], torch.full((2, 3), 94.0), rtol=0, atol=1e-4)
    torch.testing.assert_close(
        torch.stack([st["wx"], st["wy"]], -1), env.wind.mean.unsqueeze(1).expand(2, 3, 2), rtol=0, atol=1e-3
    )
    gv = torch.stack([V_XY * env.phi.cos(), V_XY * env.phi.sin()], -1) + env.wind.mean.unsqueeze(1)
    torch.testing.assert_close(env.layout.ground_velocity(o), gv, rtol=0, atol=1e-2)
    tr = env.layout.tracks(o)
    assert set(tr) == {"rel", "relv", "yaw_rate"}  # the observation carries no intent
    torch.testing.assert_close(tr["rel"][1, 0].double(), body, rtol=0, atol=0.05)
    torch.testing.assert_close(tr["relv"][1, 0].double(), bv, rtol=0, atol=1e-2)
    torch.testing.assert_close(tr["yaw_rate"][1, 0], env.r[1, order], rtol=0, atol=1e-7)


def test_neighbor_yaw_rate_is_each_neighbours_own():
    env = make_env(agents=4, clusters=1)
    env.reset()
    # from aircraft 0: 1, 3, 2 by distance; from aircraft 2: 3, 1, 0 (1 km, 3 km and 6 km gaps along x)
    td = env.load_scenario(with_start(env, [20000.0, 21000.0, 26000.0, 23000.0], 30000.0))
    env.r[0] = torch.tensor([0.01, -0.02, 0.03, -0.04])
    nxt, _ = act(env, td, 0.0)  # no yaw acceleration: every yaw rate is held over the step
    torch.testing.assert_close(env.r[0], torch.tensor([0.01, -0.02, 0.03, -0.04]))
    yr = env.layout.get(nxt["agents", "observation"], "neighbor_yaw_rate")
    torch.testing.assert_close(yr[0, 0], torch.tensor([-0.02, -0.04, 0.03]) / env.r_max)
    torch.testing.assert_close(yr[0, 2], torch.tensor([-0.04, -0.02, 0.01]) / env.r_max)
    torch.testing.assert_close(nxt["agents", "neighbor_index"][0, 0], torch.tensor([1, 3, 2]))
    torch.testing.assert_close(nxt["agents", "neighbor_index"][0, 2], torch.tensor([3, 1, 0]))


def test_datalink_carries_each_neighbours_target_and_callsign_order():
    """("agents", "datalink"): for every other aircraft, nearest first, its track and its intent: its own
    target (normalised like target_xy) and whether its index comes before this aircraft's. The observation
    is the same with and without the datalink and carries no intent."""
    env = make_env(agents=4, clusters=1, datalink=True)
    base = make_env(agents=4, clusters=1)
    assert env.layout.entries == base.layout.entries
    assert "neighbor_target_xy" not in env.layout and "neighbor_precedes" not in env.layout
    assert env.datalink.entries == (
        ("neighbor_rel_pos", 6),
        ("neighbor_rel_vel", 6),
        ("neighbor_distance", 3),
        ("neighbor_yaw_rate", 3),
        ("neighbor_target_xy", 6),
        ("neighbor_precedes", 3),
    )
    env.reset()
    xf, yf = [60000.0, 70000.0, 80000.0, 90000.0], [10000.0, 20000.0, 40000.0, 50000.0]
    td = env.load_scenario(with_start(env, [20000.0, 21000.0, 26000.0, 23000.0], 30000.0, xf=xf, yf=yf))
    dl = td["agents", "datalink"]
    assert dl.shape == (1, 4, 27)
    c = env.cfg
    xf, yf = torch.tensor(xf), torch.tensor(yf)
    tr = env.datalink.tracks(dl)
    for i, order, gaps in ((0, [1, 3, 2], [1000.0, 3000.0, 6000.0]), (2, [3, 1, 0], [3000.0, 5000.0, 6000.0])):
        want = torch.stack([xf[order] / c.space_x * 2 - 1, yf[order] / c.space_y * 2 - 1], -1)
        torch.testing.assert_close(env.datalink.get(dl, "neighbor_target_xy")[0, i], want.reshape(-1))
        torch.testing.assert_close(env.datalink.get(dl, "neighbor_precedes")[0, i], (torch.tensor(order) < i).float())
        torch.testing.assert_close(env.datalink.get(dl, "neighbor_distance")[0, i], torch.tensor(gaps) / 20000.0)
        torch.testing.assert_close(tr["target"][0, i], torch.stack([xf[order], yf[order]], -1), rtol=0, atol=0.05)
        torch.testing.assert_close(tr["precedes"][0, i], (torch.tensor(order) < i).float())
    # and it goes on with every step
    nxt, _ = act(env, td, 0.0)
    assert nxt["agents", "datalink"].shape == (1, 4, 27)
    assert torch.equal(
        env.datalink.get(nxt["agents", "datalink"], "neighbor_target_xy"), env.datalink.get(dl, "neighbor_target_xy")
    )


def test_datalink_shows_every_other_aircraft():
    """With datalink=True the env also emits every other aircraft's track (nearest first), whose first
    slots are the ones of the policy's observation; the observation itself keeps its width."""
    env = make_env(agents=5, clusters=2, neighbors=2, datalink=True)
    assert env.datalink.k == 4 and env.layout.k == 2  # the datalink: 4 neighbour slots, the policy's 2
    td = env.reset()
    obs, dl = td["agents", "observation"], td["agents", "datalink"]
    lo, dlo = env.layout, env.datalink
    assert dl.shape == (2, 5, dlo.width) and dlo.get(dl, "neighbor_rel_pos").shape[-1] == 8
    torch.testing.assert_close(dlo.get(dl, "neighbor_rel_pos")[..., :4], lo.get(obs, "neighbor_rel_pos"))
    torch.testing.assert_close(dlo.get(dl, "neighbor_rel_vel")[..., :4], lo.get(obs, "neighbor_rel_vel"))
    torch.testing.assert_close(dlo.get(dl, "neighbor_distance")[..., :2], lo.get(obs, "neighbor_distance"))
    torch.testing.assert_close(dlo.get(dl, "neighbor_yaw_rate")[..., :2], lo.get(obs, "neighbor_yaw_rate"))
    # the distances to all four others, sorted, from the positions
    x, y = env.x.double(), env.y.double()
    d = torch.hypot(x[:, :, None] - x[:, None, :], y[:, :, None] - y[:, None, :])
    d = d.masked_fill(torch.eye(5, dtype=torch.bool), float("inf")).sort(-1).values[..., :4]
    torch.testing.assert_close(
        dlo.get(dl, "neighbor_distance").double() * env.cfg.neighbor_scale, d, rtol=1e-5, atol=0.5
    )
    td["agents", "action"] = torch.zeros(2, 5, 1)
    nxt = env.step(td)["next"]
    assert nxt["agents", "observation"].shape[-1] == env.obs_dim  # the policy's observation is unchanged


def test_arc_features_encode_the_excess_burning_arcs():
    """No wind: the aim point is the target. The two arcs of length L = v t_go to the target leave the
    line of sight at +-theta with theta / sin(theta) = L / D, so the two heading errors differ by
    2 theta, average the line-of-sight angle, and the turn rate 2 v sin(theta) / D gives theta back."""
    env = make_env(agents=3, clusters=2)
    td = env.reset()
    for _ in range(4):
        nxt, td = act(env, td, torch.tensor([[0.5, -0.3, 0.0], [1.0, -1.0, 0.2]]))
    o = nxt["agents", "observation"].double()
    err, rate = env.layout.get(o, "arc_heading_error"), env.layout.get(o, "arc_turn_rate")[..., 0]
    e_left, e_right = err[..., 0] * math.pi, err[..., 1] * math.pi
    x, y, phi = env.x.double(), env.y.double(), env.phi.double()
    D = torch.hypot(env.xf.double() - x, env.yf.double() - y)
    L = V_XY * (Z0 - 4 * 2.0 * 150.0) / 150.0
    theta = wrapped(e_left - e_right) / 2
    assert torch.all(theta > 0)  # these launches have a range excess to burn
    torch.testing.assert_close(theta / torch.sin(theta), L / D, rtol=1e-4, atol=1e-4)
    los = torch.atan2(env.yf.double() - y, env.xf.double() - x) - phi
    torch.testing.assert_close(wrapped(e_left - theta), wrapped(los), rtol=0, atol=1e-4)
    torch.testing.assert_close(rate * env.r_max, 2 * V_XY * torch.sin(theta) / D, rtol=1e-4, atol=1e-6)


def test_arc_half_angle_by_hand():
    """theta / sin(theta) = q: q = pi / 2 at theta = pi / 2 (a half circle), q = 1 (no excess) at 0."""
    th = torch.tensor([math.pi / 2, math.pi / 3, 0.2], dtype=torch.float64)
    q = th / torch.sin(th)
    torch.testing.assert_close(dynamics.arc_half_angle(q), th, rtol=0, atol=1e-6)
    torch.testing.assert_close(
        dynamics.arc_half_angle(torch.tensor([1.0, 0.5], dtype=torch.float64)), torch.zeros(2, dtype=torch.float64)
    )


def test_arc_features_alone_steer_onto_the_target():
    """A two-gain loop on the arc features (fly the arc nearer the nose: yaw-rate demand 4.6 e + its
    turn rate, clockwise for the left-leaving arc, tracked by the yaw acceleration) is what the
    arc_command features give; flown, it brings every aircraft within 1 km in calm air, while
    flying straight on misses by kilometres."""
    env = make_env(agents=4, clusters=8, seed=5)
    lo = env.layout

    def by_hand(obs):
        err, rate = lo.get(obs, "arc_heading_error"), lo.get(obs, "arc_turn_rate")[..., 0]
        e_l, e_r = err[..., 0] * math.pi, err[..., 1] * math.pi
        r_n = lo.get(obs, "yaw_rate")[..., 0]
        cmd_l = ((4.6 * e_l - rate).clamp(-1, 1) - r_n).clamp(-1, 1)
        cmd_r = ((4.6 * e_r + rate).clamp(-1, 1) - r_n).clamp(-1, 1)
        cmd = lo.get(obs, "arc_command")
        torch.testing.assert_close(cmd[..., 0], cmd_l, rtol=0, atol=1e-5)  # the features are these
        torch.testing.assert_close(cmd[..., 1], cmd_r, rtol=0, atol=1e-5)
        return torch.where(e_l.abs() < e_r.abs(), cmd_l, cmd_r).unsqueeze(-1)

    misses = {}
    for name, fn in (("arc", by_hand), ("straight", lambda o: torch.zeros(o.shape[:-1] + (1,)))):
        env.set_seed(3)
        td = env.reset()
        for _ in range(env.max_steps):
            td["agents", "action"] = fn(td["agents", "observation"])
            nxt, td = env.step_and_maybe_reset(td)
        misses[name] = nxt["next", "agents", "info", "distance_km"]
    assert misses["arc"].max() < 1.0
    assert misses["straight"].mean() > 3.0


def test_wind_enters_the_observation_only_through_the_sensed_features():
    """Same scenario with and without a constant wind: only the features built from the ground
    velocity may differ (a uniform wind cancels in the neighbours' relative velocity)."""
    wind = {"mode": "constant", "max": 30}
    windy, calm = make_env(agents=3, clusters=2, wind=wind), make_env(agents=3, clusters=2, wind=wind)
    scn = windy.sample_scenario()
    scn["wind_mean"] = torch.tensor([[20.0, -10.0], [-5.0, 25.0]])
    o_w = windy.load_scenario(scn)["agents", "observation"]
    o_c = calm.load_scenario(dict(scn, wind_mean=torch.zeros(2, 2)))["agents", "observation"]
    for name, _ in windy.layout.entries:
        a, b = windy.layout.get(o_w, name), windy.layout.get(o_c, name)
        if name in (
            "ground_velocity",
            "wind_cue",
            "aim_body",
            "aim_excess",
            "arc_heading_error",
            "arc_turn_rate",
            "arc_command",
        ):
            assert not torch.allclose(a, b), name
        elif name == "neighbor_rel_vel":
            torch.testing.assert_close(a, b, rtol=0, atol=1e-5)
        else:
            assert torch.equal(a, b), name
    # the cue is the wind over 30 m/s: (20, -10)/30 and (-5, 25)/30
    cue = windy.layout.get(o_w, "wind_cue")
    assert windy.layout.slices["wind_cue"] == slice(19, 21)  # after the 19 own-state features
    torch.testing.assert_close(
        cue, torch.tensor([[2 / 3, -1 / 3], [-1 / 6, 5 / 6]]).unsqueeze(1).expand(2, 3, 2), rtol=0, atol=1e-5
    )


def test_wind_cue_is_the_sensed_wind_averaged_since_launch():
    """env.wind_estimate=mean: after k decisions the cue is the mean of the k + 1 winds at the aircraft at the
    decision instants (evaluated here from the field itself), a cluster reset mid-flight starts its mean afresh,
    and env.wind_estimate=sensed gives the wind at the decision."""
    gusty = {"mode": "gusty", "max": 30}
    env = make_env(agents=3, clusters=2, wind=gusty)
    now = make_env(agents=3, clusters=2, wind=gusty, wind_estimate="sensed")
    scn = env.sample_scenario()
    td, td_now = env.load_scenario(scn), now.load_scenario(scn)  # one scenario, wind field included

    def field_wind(e):  # m/s, [B, N, 2]: the field itself at each aircraft, at the current decision instant
        return torch.stack(e.wind(e.x, e.y, (e.t.to(e.x.dtype) * e.cfg.dt).unsqueeze(-1)), -1)

    readings = []
    for a in action_stream(6, 2, 3, seed=4, scale=1.0):
        readings.append(field_wind(env))
        cue = env.layout.get(td["agents", "observation"], "wind_cue") * 30.0
        torch.testing.assert_close(cue, torch.stack(readings).mean(0), rtol=0, atol=1e-4)
        _, td = act(env, td, a)
    assert not torch.allclose(readings[0], readings[-1], atol=0.5)  # the gusts moved the wind: the mean is not it
    keep = torch.tensor([True, False])
    td_in = td.clone()
    td_in.set("_reset", (~keep).unsqueeze(-1))
    td = env.reset(td_in)
    cue = env.layout.get(td["agents", "observation"], "wind_cue") * 30.0
    fresh = field_wind(env)
    torch.testing.assert_close(cue[1], fresh[1], rtol=0, atol=1e-4)  # the reset cluster: its first reading
    assert not torch.allclose(cue[0], fresh[0], atol=1e-3)  # the kept one: still its mean since launch
    # sensed: the wind at each decision
    for a in action_stream(3, 2, 3, seed=5, scale=1.0):
        _, td_now = act(now, td_now, a)
        torch.testing.assert_close(
            now.layout.get(td_now["agents", "observation"], "wind_cue") * 30.0, field_wind(now), rtol=0, atol=1e-4
        )


def test_the_wind_estimate_is_checked_and_in_the_layout_signature():
    with pytest.raises(ConfigError, match=r"env.wind_estimate='filtered' is invalid.*sensed.*mean"):
        make_env(wind_estimate="filtered")
    mean, sensed = make_env(), make_env(wind_estimate="sensed")
    assert mean.layout.entries == sensed.layout.entries  # the same features, read as another estimate
    assert mean.layout.signature() != sensed.layout.signature()  # actors of one cue are refused on the other
    blind = make_env(wind_cue=False), make_env(wind_cue=False, wind_estimate="sensed")
    assert blind[0].layout.signature() == blind[1].layout.signature()  # no cue, nothing to tell apart


# ---------------------------------------------------------------------------------------- 13. trajectory
def test_trajectory_recording():
    env = make_env(agents=3, clusters=2, record=True, wind={"mode": "gusty"})
    td = env.reset()
    start = torch.stack([env.x, env.y, env.z], -1).clone()
    acts = action_stream(T_STEPS, 2, 3, seed=8, scale=2.0)
    for a in acts:
        _, td = act(env, td, a)
    tr = env.trajectory()
    T = T_STEPS
    assert tr["position"].shape == (T + 1, 2, 3, 3)
    assert tr["heading"].shape == tr["yaw_rate"].shape == tr["action"].shape == (T + 1, 2, 3)
    assert tr["wind"].shape == (T + 1, 2, 3, 2)
    assert tr["target"].shape == (2, 3, 2) and tr["dt"] == DT
    assert torch.equal(tr["position"][0], start)
    assert torch.equal(tr["position"][-1], torch.stack([env.x, env.y, env.z], -1))
    torch.testing.assert_close(tr["position"][:, 0, 0, 2], torch.linspace(Z0, 0.0, T + 1))
    assert torch.all(tr["action"][0] == 0)
    torch.testing.assert_close(tr["action"][1:], acts.clamp(-1, 1))
    assert tr["yaw_rate"].abs().max() <= env.r_max * (1 + 1e-6)
    assert tr["wind"].norm(dim=-1).max() <= 30.0 + 1e-4
    # the wind recorded at the end is the field at the final positions and time
    wx, wy = env.wind(env.x, env.y, torch.full((2, 1), T * DT))
    torch.testing.assert_close(tr["wind"][-1], torch.stack([wx, wy], -1))
    assert torch.equal(tr["target"], torch.stack([env.xf, env.yf], -1))
    # a new episode starts a new record
    env.reset()
    assert env.trajectory()["position"].shape == (1, 2, 3, 3)


def test_trajectory_needs_record():
    env = make_env(agents=3, clusters=1)
    env.reset()
    with pytest.raises(ConfigError, match="record"):
        env.trajectory()


def test_neighbor_index_names_the_observed_neighbours():
    """("agents", "neighbor_index") [B, N, k]: slot s holds the aircraft whose distance is the s-th
    neighbour distance feature of the observation (checked against the positions)."""
    env = make_env(agents=6, clusters=3, neighbors=3)
    td = env.reset()
    nxt, _ = act(env, td, 0.3)
    idx = nxt["agents", "neighbor_index"]
    assert idx.shape == (3, 6, 3) and idx.dtype == torch.long
    observed = env.layout.get(nxt["agents", "observation"], "neighbor_distance") * env.cfg.neighbor_scale  # m
    xj = torch.gather(env.x.unsqueeze(1).expand(-1, 6, -1), -1, idx)
    yj = torch.gather(env.y.unsqueeze(1).expand(-1, 6, -1), -1, idx)
    true = torch.hypot(xj - env.x.unsqueeze(-1), yj - env.y.unsqueeze(-1))
    torch.testing.assert_close(observed, true, rtol=1e-5, atol=0.5)
    assert torch.all(idx != torch.arange(6).view(1, 6, 1))  # never itself


def test_a_miss_that_pays_more_than_a_hit_is_refused():
    """Eq. 10 must fall with the miss: with 50 per km, a hit at 5 km pays 10 - 250 = -240, so M = -20 would pay a
    miss beyond 5 km more than any hit past 0.6 km; refused, naming the field and the bound. At the bound: taken."""
    from glider_torchrl.checks import ConfigError

    with pytest.raises(ConfigError, match=r"reward\.M.*-240"):
        RewardConfig(terminal_gain=50.0, M=-20.0).validate()
    RewardConfig(terminal_gain=50.0, M=-240.0).validate()
    with pytest.raises(ConfigError, match=r"reward\.M"):
        RewardConfig(M=-14.0).validate()  # 10 - 5 x 5 = -15


def test_the_flight_is_differentiable_in_the_actions_and_through_the_observation():
    """The return of a whole gusty flight, its actions fed back from the observation, has a finite gradient (the
    self-pairs' distances and the arc features at t_go = 0 are where a sqrt sits at 0), and the final position's
    derivative in the first action agrees with a central finite difference of the same flight."""
    torch.manual_seed(0)
    w = torch.zeros(observation_layout(ScenarioConfig(agents=3, neighbors=2)).width, requires_grad=True)
    base = (torch.rand(T_STEPS, 2, 3) - 0.5) * 0.6

    def flight(first: torch.Tensor):
        env = make_env(agents=3, clusters=2, wind={"mode": "gusty", "max": 30.0}, datalink=True)
        env.set_seed(3)
        td, ret = env.reset(), 0.0
        for t in range(T_STEPS):
            feedback = 0.1 * torch.tanh(td.get(("agents", "observation")) @ w)
            a = (base[t] + (first if t == 0 else 0.0) + feedback).unsqueeze(-1)
            nxt, td = act_with_grad(env, td, a)
            ret = ret + nxt.get(("agents", "reward")).sum()
        return ret, env.y[0, 1]

    first = torch.zeros(2, 3, requires_grad=True)
    ret, y_end = flight(first)
    (g_w,) = torch.autograd.grad(ret, w, retain_graph=True)
    (g_first,) = torch.autograd.grad(y_end, first)
    assert torch.isfinite(g_w).all() and g_w.abs().sum() > 0
    h = 0.05
    with torch.no_grad():
        e = torch.zeros(2, 3)
        e[0, 1] = h
        fd = (flight(e)[1] - flight(-e)[1]) / (2 * h)
    assert abs(float(g_first[0, 1]) - float(fd)) <= 0.02 * abs(float(fd)), (float(g_first[0, 1]), float(fd))


def act_with_grad(env, td, action):
    """act() without the clone of the action, so the step keeps its graph."""
    td = td.clone(False)
    td.set(("agents", "action"), action)
    out = env.step(td)
    return out["next"], step_mdp(out)
