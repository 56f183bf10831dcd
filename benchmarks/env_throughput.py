"""Throughput of `GliderClusterEnv` against a per-aircraft Python loop of the same step.

    python benchmarks/env_throughput.py [--device cpu|cuda] [--seconds 3] [--wind gusty|constant|none]
                                        [--compile both|on|off]

1. The batched env, N = 12 aircraft, B in {1, 64, 1024} clusters, random policy (uniform actions in
   [-1, 1]) driven through `env.step_and_maybe_reset`, so the resets at episode ends are timed too.
   After a warm-up the time of one step is estimated, a fixed number of steps is chosen to fill about
   `--seconds`, and those steps are timed with time.perf_counter. Each B runs twice: in eager mode
   (env.compile=false, the library default) and with env.compile=true (the step fused by
   torch.compile; the one-off compile falls in the untimed warm-up).
2. A reference: what most MADDPG code does, a Python class per aircraft holding floats and a
   `for cluster in clusters: for aircraft in cluster:` loop doing the same work per decision:
   exact yaw integration with the rate clamp (as dynamics.yaw_at), one RK4 step of the position in the
   same gust field (evaluated per aircraft with `math`), the reward terms of Eqs. 4-8 and 10 plus r_a,
   pair separations, and the same observation per aircraft with a k-nearest-neighbour search that
   loops over the other aircraft. Episode ends are reset in Python (rejection-sampled launch points
   and reachable targets, a new wind field). Before timing, the loop and the env are checked to give
   the same positions from the same state and actions with zero wind (the script aborts otherwise).
3. A table, then as the last line one JSON object:
   {"agent_steps_per_s": {"1": .., "64": .., "1024": ..}, "loop_agent_steps_per_s": .., "speedup_vs_loop": ..,
    "compile": true, "eager_agent_steps_per_s": {..}, "eager_speedup_vs_loop": ..}
   with agent-steps/s = B * N * steps / seconds and speedup = env at B=1024 / loop at B=64. The
   headline keys are those of env.compile=true (the configuration conf/env/paper.yaml runs), the
   eager_* keys those of env.compile=false; with --compile on|off only one mode runs and the
   headline keys are that mode's.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import sys
import time

import numpy as np
import torch
from tensordict import TensorDict

from glider_torchrl.env import GliderClusterEnv
from glider_torchrl.env.observation import ARC_KP, ARC_RATE_CLIP, EXCESS_SCALE, WIND_SCALE
from glider_torchrl.env.reward import RewardConfig
from glider_torchrl.sim.config import ScenarioConfig as EnvConfig
from glider_torchrl.sim.config import WindConfig
from glider_torchrl.sim.scenario import path_window
from glider_torchrl.sim.wind import GUST_FRACTION, GUST_MODES, GUST_PERIOD_S, GUST_WAVELENGTH_KM

N_AGENTS = 12
ENV_BATCHES = (1, 64, 1024)
LOOP_BATCH = 64


# ====================================================================== batched env
def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def bench_env(B: int, device: str, seconds: float, wind_mode: str, compile_step: bool, warmup: int = 20) -> dict:
    env = GliderClusterEnv(
        env={"agents": N_AGENTS, "clusters": B, "compile": compile_step},
        wind={"mode": wind_mode},
        device=device,
        seed=0,
    )
    dev = env.device
    gen = torch.Generator(device=dev)
    gen.manual_seed(1)
    td = env.reset()

    def run(steps: int) -> float:
        nonlocal td
        _sync(dev)
        t0 = time.perf_counter()
        for _ in range(steps):
            td["agents", "action"] = torch.rand(B, N_AGENTS, 1, generator=gen, device=dev) * 2.0 - 1.0
            _, td = env.step_and_maybe_reset(td)
        _sync(dev)
        return time.perf_counter() - t0

    calib = max(5, warmup // 2)
    run(warmup)  # warm-up: allocator, first reset, lazy TorchRL/tensordict setup
    per_step = run(calib) / calib  # calibration of the fixed step count
    steps = max(10, int(math.ceil(seconds / per_step)))
    elapsed = run(steps)
    done0 = warmup + calib  # all clusters start together, so episodes end together every max_steps
    resets = (done0 + steps) // env.max_steps - done0 // env.max_steps
    return {
        "B": B,
        "steps": steps,
        "seconds": elapsed,
        "resets": resets,
        "agent_steps_per_s": B * N_AGENTS * steps / elapsed,
    }


# ====================================================================== per-aircraft Python reference
def yaw_at(phi0: float, r0: float, u: float, tau: float, r_max: float) -> tuple[float, float]:
    """Scalar twin of dynamics.yaw_at: exact heading/yaw rate under constant u, rate clamped."""
    if u == 0.0:
        t1 = tau
    else:
        bound = r_max if u >= 0.0 else -r_max
        t1 = min(tau, max((bound - r0) / u, 0.0))
    r1 = r0 + u * t1
    return phi0 + r0 * t1 + 0.5 * u * t1 * t1 + r1 * (tau - t1), r1


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def _clip1(a: float) -> float:
    return min(max(a, -1.0), 1.0)


def arc_half_angle(q: float, iters: int = 6) -> float:
    """Scalar twin of dynamics.arc_half_angle: theta / sin(theta) = q by Newton from above."""
    q = max(q, 1.0)
    th = min(math.sqrt(6.0 * (q - 1.0)), math.pi - 1e-3)
    for _ in range(iters):
        h = th - q * math.sin(th)
        if h > 0:
            th = th - h / max(1.0 - q * math.cos(th), 1e-6)
        th = min(max(th, 0.0), math.pi - 1e-3)
    return th


def turn_then_straight_length(px, py, phi, tx, ty, radius):
    """Scalar twin of dynamics.turn_then_straight_length (Dubins CS path, free final heading)."""
    best = math.inf
    for s in (1.0, -1.0):
        cx, cy = px - s * radius * math.sin(phi), py + s * radius * math.cos(phi)
        dx, dy = tx - cx, ty - cy
        rho = math.sqrt(dx * dx + dy * dy)
        if rho < radius:
            continue
        tangent = math.sqrt(max(rho * rho - radius * radius, 0.0))
        theta_q = math.atan2(dy, dx) - s * math.acos(min(radius / max(rho, 1e-9), 1.0))
        arc = (s * (theta_q - math.atan2(py - cy, px - cx))) % (2 * math.pi)
        best = min(best, radius * arc + tangent)
    return best


class Aircraft:
    __slots__ = (
        "x",
        "y",
        "x0",
        "y0",
        "z",
        "phi",
        "r",
        "xf",
        "yf",
        "a_prev",
        "d_prev",
        "min_sep",
        "out",
        "hits",
        "gvx",
        "gvy",
        "wx",
        "wy",
        "wmx",
        "wmy",
        "dist_km",
        "d",
    )

    def __init__(self, x, y, phi, xf, yf, z):
        self.x, self.y, self.phi, self.xf, self.yf, self.z = x, y, phi, xf, yf, z
        self.x0, self.y0 = x, y  # position at the start of the current step
        self.r = self.a_prev = self.d_prev = 0.0
        self.min_sep = math.inf
        self.out = False
        self.hits = set()
        self.gvx = self.gvy = self.wx = self.wy = self.wmx = self.wmy = self.dist_km = self.d = 0.0


class LoopCluster:
    """One cluster of aircraft stepped one aircraft at a time with Python floats."""

    def __init__(self, cfg: EnvConfig, wcfg: WindConfig, rcfg: RewardConfig, rng: random.Random):
        self.c, self.w, self.rc, self.rng = cfg, wcfg, rcfg, rng
        self.r_max = cfg.yaw_rate_max
        self.max_steps = cfg.steps
        self.t = 0
        self.aircraft: list[Aircraft] = []
        self.mean = (0.0, 0.0)
        self.modes: list[tuple[float, float, float, float, float, float]] = []  # ax, ay, kx, ky, omega, psi

    # ---------------------------------------------------------------- wind, same formula as WindField
    def wind(self, x: float, y: float, t: float) -> tuple[float, float]:
        wx, wy = self.mean
        if self.w.mode != "gusty":
            return wx, wy
        for ax, ay, kx, ky, om, psi in self.modes:
            c = math.cos(kx * x + ky * y - om * t + psi)
            wx += ax * c
            wy += ay * c
        speed = math.sqrt(wx * wx + wy * wy)
        scale = min(self.w.max / max(speed, 1e-9), 1.0)
        return wx * scale, wy * scale

    def sample_wind(self) -> None:
        w, u = self.w, self.rng.random
        self.modes = []
        if w.mode == "none" or w.max == 0:
            self.mean = (0.0, 0.0)
            return
        gust = GUST_FRACTION if w.mode == "gusty" else 0.0
        speed, ang = u() * w.max * (1.0 - gust), u() * 2 * math.pi
        self.mean = (speed * math.cos(ang), speed * math.sin(ang))
        if gust == 0.0:
            return
        m = GUST_MODES
        ws = [u() for _ in range(m)]
        total, share = sum(ws), u()
        lo, hi = (v * 1000.0 for v in GUST_WAVELENGTH_KM)
        plo, phi_ = GUST_PERIOD_S
        for i in range(m):
            mag = ws[i] / total * gust * w.max * share
            aa, ka = u() * 2 * math.pi, u() * 2 * math.pi
            kk = 2 * math.pi / (lo * (hi / lo) ** u())
            self.modes.append(
                (
                    mag * math.cos(aa),
                    mag * math.sin(aa),
                    kk * math.cos(ka),
                    kk * math.sin(ka),
                    2 * math.pi / (plo * (phi_ / plo) ** u()),
                    u() * 2 * math.pi,
                )
            )

    # ---------------------------------------------------------------- reset
    def reset(self) -> list[np.ndarray]:
        """Rejection-sample launch points, headings and reachable, separated targets per aircraft."""
        c, u = self.c, self.rng.uniform
        lo, hi = path_window(c, self.w)
        h_lo, h_hi = math.radians(c.heading_deg[0]), math.radians(c.heading_deg[1])
        self.aircraft = []
        for _ in range(int(c.agents)):
            for _try in range(1000):
                x0, y0 = u(*c.start_x), u(*c.start_y)
                if all(math.hypot(x0 - o.x, y0 - o.y) >= c.min_start_separation for o in self.aircraft):
                    break
            phi0 = u(h_lo, h_hi)
            for _try in range(1000):
                dist, bearing = u(lo, hi), phi0 + u(-math.pi / 2, math.pi / 2)
                tx, ty = x0 + dist * math.cos(bearing), y0 + dist * math.sin(bearing)
                if not (c.target_x[0] <= tx <= c.target_x[1] and c.target_y[0] <= ty <= c.target_y[1]):
                    continue
                if not lo <= turn_then_straight_length(x0, y0, phi0, tx, ty, c.turn_radius) <= hi:
                    continue
                if all(math.hypot(tx - o.xf, ty - o.yf) >= c.min_target_separation for o in self.aircraft):
                    break
            self.aircraft.append(Aircraft(x0, y0, phi0, tx, ty, c.z0))
        self.sample_wind()
        return self.start()

    def start(self) -> list[np.ndarray]:
        """Initialise the running terms of a freshly loaded state; returns the reset observations."""
        self.t = 0
        for ac in self.aircraft:
            ac.z, ac.r, ac.a_prev = self.c.z0, 0.0, 0.0
            ac.dist_km = math.hypot(ac.x - ac.xf, ac.y - ac.yf) / 1000.0
            ac.d_prev = abs(ac.z / self.c.v_z * self.c.v_xy / 1000.0 - ac.dist_km)
            ac.min_sep, ac.out, ac.hits = math.inf, False, set()
        obs, _, _ = self._post_step(None, with_reward=False)
        return obs

    # ---------------------------------------------------------------- step
    def step(self, actions) -> tuple[list[np.ndarray], list[float], bool]:
        c = self.c
        h = c.dt / 1
        t0 = self.t * c.dt
        v, r_max, wind = c.v_xy, self.r_max, self.wind
        for ac, a in zip(self.aircraft, actions):
            a = min(max(float(a), -1.0), 1.0)
            u = a * c.u_max
            x, y, phi, r = ac.x, ac.y, ac.phi, ac.r
            ac.x0, ac.y0 = x, y
            for k in range(1):
                ts = t0 + k * h
                phi_m, _ = yaw_at(phi, r, u, 0.5 * h, r_max)
                phi_e, r_e = yaw_at(phi, r, u, h, r_max)
                cm, sm = math.cos(phi_m), math.sin(phi_m)
                wx, wy = wind(x, y, ts)
                k1x, k1y = v * math.cos(phi) + wx, v * math.sin(phi) + wy
                wx, wy = wind(x + 0.5 * h * k1x, y + 0.5 * h * k1y, ts + 0.5 * h)
                k2x, k2y = v * cm + wx, v * sm + wy
                wx, wy = wind(x + 0.5 * h * k2x, y + 0.5 * h * k2y, ts + 0.5 * h)
                k3x, k3y = v * cm + wx, v * sm + wy
                wx, wy = wind(x + h * k3x, y + h * k3y, ts + h)
                k4x, k4y = v * math.cos(phi_e) + wx, v * math.sin(phi_e) + wy
                x += (h / 6.0) * (k1x + 2 * k2x + 2 * k3x + k4x)
                y += (h / 6.0) * (k1y + 2 * k2y + 2 * k3y + k4y)
                phi, r = phi_e, r_e
            ac.x, ac.y, ac.phi, ac.r = x, y, math.atan2(math.sin(phi), math.cos(phi)), r
        self.t += 1
        return self._post_step(actions, with_reward=True)

    def _post_step(self, actions, with_reward: bool):
        c, rc = self.c, self.rc
        acs = self.aircraft
        n = len(acs)
        z = max(c.z0 - c.v_z * c.dt * self.t, 0.0)
        done = self.t >= self.max_steps
        tw = self.t * c.dt
        for ac in acs:  # ground velocity and wind at the new state, Eqs. 4-5
            ac.z = z
            ac.wx, ac.wy = self.wind(ac.x, ac.y, tw)
            ac.wmx, ac.wmy = ac.wmx + (ac.wx - ac.wmx) / (self.t + 1), ac.wmy + (ac.wy - ac.wmy) / (self.t + 1)
            ac.gvx, ac.gvy = c.v_xy * math.cos(ac.phi) + ac.wx, c.v_xy * math.sin(ac.phi) + ac.wy
            ac.dist_km = math.sqrt((ac.x - ac.xf) ** 2 + (ac.y - ac.yf) ** 2) / 1000.0
            ac.d = abs(z / c.v_z * c.v_xy / 1000.0 - ac.dist_km)
        obs, rewards = [], []
        for i, ac in enumerate(acs):
            # pair distances by looping over the other aircraft: k-NN at the instant; separation and
            # collisions over the step (closest approach of the straight-line relative motion)
            others, swept = [], []
            for j in range(n):
                if j != i:
                    o = acs[j]
                    rx1, ry1 = o.x - ac.x, o.y - ac.y
                    others.append((math.sqrt(rx1 * rx1 + ry1 * ry1), j))
                    if with_reward:
                        rx0, ry0 = o.x0 - ac.x0, o.y0 - ac.y0
                        drx, dry = rx1 - rx0, ry1 - ry0
                        s = min(max(-(rx0 * drx + ry0 * dry) / max(drx * drx + dry * dry, 1e-6), 0.0), 1.0)
                        swept.append((math.hypot(rx0 + s * drx, ry0 + s * dry), j))
            if not with_reward:
                swept = others
            sep = min(swept)[0] if swept else math.inf
            close = [j for dd, j in swept if dd < c.collision_radius]
            if with_reward:
                a = min(max(float(actions[i]), -1.0), 1.0)
                inside = ac.d < rc.d_window_km and ac.d_prev < rc.d_window_km
                r_d = rc.d_bonus if inside else rc.d_gain * (ac.d_prev - ac.d)  # Eq. 6
                r_u = 1.0 - abs(a) - abs(a - ac.a_prev)  # Eq. 7
                r_f = 0.0
                if done:  # Eqs. 9-10
                    r_f = rc.K - rc.terminal_gain * ac.dist_km if ac.dist_km <= rc.hit_km else rc.M
                outside = ac.x < 0 or ac.x > c.space_x or ac.y < 0 or ac.y > c.space_y
                r_a = rc.r_a if (close or outside) else 0.0
                rewards.append(rc.K1 * r_d + rc.K2 * r_u + r_f + r_a)  # Eq. 8 plus r_f, r_a
                ac.hits.update(close)
                ac.out = ac.out or outside
                ac.d_prev, ac.a_prev = ac.d, a  # before the observation, which shows a_t as previous action
            ac.min_sep = min(ac.min_sep, sep)
            obs.append(self._observation(ac, others))
        return obs, rewards, done

    def _observation(self, ac: Aircraft, others) -> np.ndarray:
        c = self.c
        v, total = c.v_xy, c.v_xy * c.t_f
        cphi, sphi = math.cos(ac.phi), math.sin(ac.phi)
        t_go = ac.z / c.v_z
        path_left = t_go * v
        dx, dy = ac.xf - ac.x, ac.yf - ac.y
        dist = ac.dist_km * 1000.0
        los = math.atan2(dy, dx) - ac.phi
        f = [
            ac.x / c.space_x * 2 - 1,
            ac.y / c.space_y * 2 - 1,
            ac.z / c.z0,
            cphi,
            sphi,
            c.v_z / v,
            ac.xf / c.space_x * 2 - 1,
            ac.yf / c.space_y * 2 - 1,
            ac.r / self.r_max,
            ac.gvx / v,
            ac.gvy / v,
            (cphi * dx + sphi * dy) / total,
            (-sphi * dx + cphi * dy) / total,
            dist / total,
            math.cos(los),
            math.sin(los),
            (path_left - dist) / EXCESS_SCALE,
            t_go / c.t_f,
            ac.a_prev,
        ]
        ex, ey = (ac.gvx - v * cphi, ac.gvy - v * sphi) if c.wind_estimate == "sensed" else (ac.wmx, ac.wmy)
        ax, ay = dx - ex * t_go, dy - ey * t_go
        aim = math.sqrt(ax * ax + ay * ay)
        if c.wind_cue:
            f += [
                ex / WIND_SCALE,
                ey / WIND_SCALE,
                (cphi * ax + sphi * ay) / total,
                (-sphi * ax + cphi * ay) / total,
                (path_left - aim) / EXCESS_SCALE,
            ]
        if c.arc_features:
            aim = max(aim, 1.0)
            theta = arc_half_angle(path_left / aim)
            eps = math.atan2(ay, ax) - ac.phi
            e_l, e_r = _wrap(eps + theta), _wrap(eps - theta)
            rate = min(2 * v * math.sin(theta) / aim / self.r_max, ARC_RATE_CLIP)
            f += [
                e_l / math.pi,
                e_r / math.pi,
                rate,
                _clip1(_clip1(ARC_KP * e_l - rate) - ac.r / self.r_max),
                _clip1(_clip1(ARC_KP * e_r + rate) - ac.r / self.r_max),
            ]
        k = int(c.neighbors)
        if k > 0:
            nearest = sorted(others)[:k]
            rel, relv, nd, nr = [], [], [], []
            for dd, j in nearest:
                o = self.aircraft[j]
                rx, ry = o.x - ac.x, o.y - ac.y
                rvx, rvy = o.gvx - ac.gvx, o.gvy - ac.gvy
                rel += [(cphi * rx + sphi * ry) / c.neighbor_scale, (-sphi * rx + cphi * ry) / c.neighbor_scale]
                relv += [(cphi * rvx + sphi * rvy) / v, (-sphi * rvx + cphi * rvy) / v]
                nd.append(dd / c.neighbor_scale)
                nr.append(o.r / self.r_max)
            f += rel + relv + nd + nr
        return np.asarray(f, dtype=np.float32)


def load_from_env(cluster: LoopCluster, env: GliderClusterEnv, b: int) -> list[np.ndarray]:
    """Copy cluster b's freshly reset state (and wind field) from the env into a loop cluster."""
    g = lambda t: t[b].double().cpu().tolist()  # noqa: E731
    xs, ys, phis, xfs, yfs = g(env.x), g(env.y), g(env.phi), g(env.xf), g(env.yf)
    cluster.aircraft = [Aircraft(xs[i], ys[i], phis[i], xfs[i], yfs[i], cluster.c.z0) for i in range(len(xs))]
    wp = {k: v[b].double().cpu() for k, v in env.wind.params().items()}
    cluster.mean = tuple(wp["mean"].tolist())
    cluster.modes = [
        tuple(wp["amp"][m].tolist()) + tuple(wp["k"][m].tolist()) + (float(wp["omega"][m]), float(wp["psi"][m]))
        for m in range(wp["omega"].shape[0])
    ]
    return cluster.start()  # a freshly reset state: yaw rate 0, as in env.load_scenario


def sanity_check(wind_mode: str, steps: int = 5, B: int = 2) -> dict:
    """Same initial state and actions through the env and the loop; positions must agree."""
    env = GliderClusterEnv(env={"agents": N_AGENTS, "clusters": B}, wind={"mode": wind_mode}, seed=3)
    env.reset()
    loops = [LoopCluster(env.cfg, env.wind_cfg, env.reward_cfg, random.Random(0)) for _ in range(B)]
    for b, cl in enumerate(loops):
        load_from_env(cl, env, b)
    gen = torch.Generator().manual_seed(7)
    for _ in range(steps):
        act = torch.rand(B, N_AGENTS, 1, generator=gen) * 2 - 1
        td = env.step(_action_td(env, act))
        loop_out = [cl.step(act[b, :, 0].tolist()) for b, cl in enumerate(loops)]
    pos_env = torch.stack([env.x, env.y], -1).double().numpy()
    pos_loop = np.array([[[ac.x, ac.y] for ac in cl.aircraft] for cl in loops])
    rew_env = td["next", "agents", "reward"][..., 0].double().numpy()
    rew_loop = np.array([o[1] for o in loop_out])
    obs_env = td["next", "agents", "observation"].double().numpy()
    obs_loop = np.array([np.stack(o[0]) for o in loop_out]).astype(np.float64)
    return {
        "pos": float(np.abs(pos_env - pos_loop).max()),
        "pos_ok": bool(np.allclose(pos_loop, pos_env, rtol=1e-6, atol=0.5)),  # m; env is float32
        "reward": float(np.abs(rew_env - rew_loop).max()),
        "obs": float(np.abs(obs_env - obs_loop).max()),
    }


def _action_td(env: GliderClusterEnv, act: torch.Tensor) -> TensorDict:
    B = env.batch_size[0]
    return TensorDict({"agents": TensorDict({"action": act}, batch_size=(B, N_AGENTS))}, batch_size=(B,))


def bench_loop(B: int, seconds: float, wind_mode: str, warmup: int = 3) -> dict:
    cfg = EnvConfig(agents=N_AGENTS, clusters=B).validate()
    wcfg = WindConfig(mode=wind_mode).validate()
    rcfg = RewardConfig().validate()
    rng = random.Random(0)
    clusters = [LoopCluster(cfg, wcfg, rcfg, rng) for _ in range(B)]
    for cl in clusters:
        cl.reset()
    nprng = np.random.default_rng(1)

    def run(steps: int) -> float:
        t0 = time.perf_counter()
        for _ in range(steps):
            actions = nprng.uniform(-1.0, 1.0, size=(B, N_AGENTS)).tolist()  # random policy
            for cluster, act in zip(clusters, actions):
                _, _, done = cluster.step(act)
                if done:
                    cluster.reset()
        return time.perf_counter() - t0

    run(warmup)
    per_step = run(warmup) / warmup
    steps = max(1, int(math.ceil(seconds / per_step)))
    elapsed = run(steps)
    done0 = 2 * warmup
    resets = (done0 + steps) // cfg.steps - done0 // cfg.steps
    return {
        "B": B,
        "steps": steps,
        "seconds": elapsed,
        "resets": resets,
        "agent_steps_per_s": B * N_AGENTS * steps / elapsed,
    }


# ====================================================================== main
def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--device", default="cpu", help="torch device of the env: cpu (default) or cuda")
    p.add_argument("--seconds", type=float, default=3.0, help="timed seconds per configuration (default 3)")
    p.add_argument("--wind", default="gusty", choices=list(WindConfig.MODES), help="wind mode (default gusty, max 30)")
    p.add_argument(
        "--compile",
        default="both",
        choices=["both", "on", "off"],
        help="env.compile modes to time (default both: eager and torch.compile)",
    )
    args = p.parse_args(argv)
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        p.error("--device cuda given but torch.cuda.is_available() is False")

    load1 = os.getloadavg()[0]
    print(
        f"cpu cores: {os.cpu_count()}, torch threads: {torch.get_num_threads()}, 1-min load average at start: "
        f"{load1:.2f}"
    )
    if load1 > 0.5:
        print(
            "WARNING: other processes are using the CPU; the multi-threaded env timings suffer much more from "
            "contention than the single-threaded loop, so treat these numbers as a lower bound",
            file=sys.stderr,
        )
    chk = sanity_check("none")
    print(
        f"sanity check, zero wind, 5 steps, B=2 N={N_AGENTS}: max |pos env - pos loop| = {chk['pos']:.3g} m, "
        f"max |reward diff| = {chk['reward']:.3g}, max |obs diff| = {chk['obs']:.3g}"
    )
    if not chk["pos_ok"]:
        print(
            "ERROR: the per-aircraft loop and the env disagree on positions with zero wind; aborting", file=sys.stderr
        )
        return 1
    if not (chk["reward"] < 1e-4 and chk["obs"] < 1e-4):
        print(
            "WARNING: positions agree but rewards/observations differ between the loop and the env "
            "(has env.py changed?); the timing comparison may be of unequal work",
            file=sys.stderr,
        )
    chk_g = sanity_check("gusty")
    print(
        f"(info) same check in the gusty field: max |pos diff| = {chk_g['pos']:.3g} m, "
        f"max |reward diff| = {chk_g['reward']:.3g}, max |obs diff| = {chk_g['obs']:.3g}"
    )

    modes = {"both": [False, True], "on": [True], "off": [False]}[args.compile]
    rows = []
    for compile_step in modes:
        tag = "compiled" if compile_step else "eager"
        for B in ENV_BATCHES:
            rows.append(
                (f"env {tag} ({args.device})", bench_env(B, args.device, args.seconds, args.wind, compile_step))
            )
    rows.append(("python loop (cpu)", bench_loop(LOOP_BATCH, args.seconds, args.wind)))

    print(
        f"\nGliderClusterEnv throughput, N={N_AGENTS} aircraft per cluster, wind={args.wind}, "
        f"torch threads={torch.get_num_threads()}, random policy, step_and_maybe_reset"
    )
    print(f"{'implementation':<22}{'B':>6}{'steps':>8}{'seconds':>9}{'ms/step':>10}{'resets':>8}{'agent-steps/s':>16}")
    for name, r in rows:
        print(
            f"{name:<22}{r['B']:>6}{r['steps']:>8}{r['seconds']:>9.2f}"
            f"{1e3 * r['seconds'] / r['steps']:>10.3f}{r['resets']:>8}"
            f"{r['agent_steps_per_s']:>16,.0f}"
        )
    loop_rate = rows[-1][1]["agent_steps_per_s"]
    rates = {}
    for tag in ("eager", "compiled"):
        r = {str(row["B"]): round(row["agent_steps_per_s"], 1) for name, row in rows if name.startswith(f"env {tag}")}
        if r:
            rates[tag] = r
            print(f"speedup, env ({tag}) at B=1024 vs python loop at B={LOOP_BATCH}: {r['1024'] / loop_rate:.1f}x")
    head = "compiled" if "compiled" in rates else "eager"
    result = {
        "agent_steps_per_s": rates[head],
        "loop_agent_steps_per_s": round(loop_rate, 1),
        "speedup_vs_loop": round(rates[head]["1024"] / loop_rate, 2),
        "compile": head == "compiled",
    }
    if head == "compiled" and "eager" in rates:
        result["eager_agent_steps_per_s"] = rates["eager"]
        result["eager_speedup_vs_loop"] = round(rates["eager"]["1024"] / loop_rate, 2)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
