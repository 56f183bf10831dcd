"""`GliderClusterEnv`: B independent clusters of N gliding aircraft as one batched TorchRL env.

Keys (B = clusters, N = aircraft):
    ("agents", "observation")  [B, N, obs_dim]  each aircraft's own onboard observation
    ("agents", "action")       [B, N, 1]        normalised yaw acceleration in [-1, 1] (u = a u_max)
    ("agents", "reward")       [B, N, 1]        r_t + r_f + r_a (Eqs. 8, 10 and r_a)
    ("agents", "done"/"terminated") [B, N, 1]   True at t = t_f for every aircraft
    ("agents", "info", ...)    [B, N, 1]        reward terms and episode metrics, for logging
    "done"/"terminated"        [B, 1]

Everything is tensor arithmetic over [B, N]: no Python loop over clusters or aircraft.
"""
from __future__ import annotations

import hashlib

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from . import dynamics, reward, scenario
from .config import ConfigError, EnvConfig, RewardConfig, WindConfig, from_mapping
from .wind import WindField

WIND_SCALE = 30.0  # m/s, fixed normalisation of the wind cue (independent of wind.max)
EXCESS_SCALE = 10000.0  # m, normalisation of the range excess

INFO_KEYS = ("r_d", "r_u", "r_f", "r_a", "distance_km", "path_error_km",
             "min_separation_km", "collisions", "collided", "out_of_area")


def observation_layout(cfg: EnvConfig) -> list[tuple[str, int]]:
    """Names and sizes of the observation features, in order."""
    layout = [
        ("position_xyz", 3), ("heading_cos_sin", 2), ("v_z", 1), ("target_xy", 2), ("yaw_rate", 1),
        ("ground_velocity", 2), ("target_body", 2), ("distance", 1), ("los_cos_sin", 2),
        ("range_excess", 1), ("time_to_go", 1), ("previous_action", 1),
    ]
    if cfg.wind_cue:
        layout += [("wind_cue", 2), ("aim_body", 2), ("aim_excess", 1)]
    if cfg.neighbors > 0:
        layout += [("neighbor_rel_pos", 2 * cfg.neighbors), ("neighbor_rel_vel", 2 * cfg.neighbors),
                   ("neighbor_distance", cfg.neighbors)]
    return layout


def layout_signature(layout) -> str:
    return hashlib.sha1(repr(list(map(tuple, layout))).encode()).hexdigest()[:12]


class GliderClusterEnv(EnvBase):
    batch_locked = True

    def __init__(self, env: EnvConfig | dict | None = None, wind: WindConfig | dict | None = None,
                 reward_cfg: RewardConfig | dict | None = None, device="cpu", seed: int | None = None):
        self.cfg = from_mapping(EnvConfig, env or {}).validate()
        self.wind_cfg = from_mapping(WindConfig, wind or {}).validate()
        self.reward_cfg = from_mapping(RewardConfig, reward_cfg or {}).validate()
        c = self.cfg
        self.n_agents = int(c.agents)
        B, N = int(c.clusters), self.n_agents
        super().__init__(batch_size=torch.Size([B]), device=torch.device(device))
        self.layout = observation_layout(c)
        self.obs_dim = sum(s for _, s in self.layout)
        self.max_steps = c.steps
        self.r_max = c.yaw_rate_max
        self.rng = torch.Generator(device=self.device)
        self.rng.manual_seed(0 if seed is None else int(seed))
        self.wind = WindField(self.wind_cfg, B, self.device)
        scenario.path_window(c, self.wind_cfg)  # fails early on an empty geometry
        self._make_specs(B, N)
        self._alloc_state(B, N)
        self.recording: list[dict] | None = [] if c.record else None
        # env.compile: fuse the whole step into one graph with torch.compile (one-off compile cost)
        self._advance = torch.compile(self._advance_impl, dynamic=False) if c.compile else self._advance_impl
        # a trial draw: fails at construction when the geometry leaves no reachable target
        trial = torch.Generator(device=self.device)
        trial.manual_seed(12345)
        scenario.sample(c, self.wind_cfg, min(B, 8), trial, self.device)

    # ------------------------------------------------------------------ specs and state
    def _make_specs(self, B: int, N: int) -> None:
        dev = self.device
        info = Composite({k: Unbounded(shape=(B, N, 1), device=dev) for k in INFO_KEYS}, shape=(B, N), device=dev)
        self.observation_spec = Composite(
            agents=Composite(observation=Unbounded(shape=(B, N, self.obs_dim), device=dev), info=info,
                             shape=(B, N), device=dev),
            shape=(B,), device=dev)
        self.action_spec = Composite(
            agents=Composite(action=Bounded(-1.0, 1.0, shape=(B, N, 1), device=dev), shape=(B, N), device=dev),
            shape=(B,), device=dev)
        self.reward_spec = Composite(
            agents=Composite(reward=Unbounded(shape=(B, N, 1), device=dev), shape=(B, N), device=dev),
            shape=(B,), device=dev)
        flag = lambda *s: Categorical(2, shape=s, dtype=torch.bool, device=dev)  # noqa: E731
        self.done_spec = Composite(
            done=flag(B, 1), terminated=flag(B, 1),
            agents=Composite(done=flag(B, N, 1), terminated=flag(B, N, 1), shape=(B, N), device=dev),
            shape=(B,), device=dev)

    def _alloc_state(self, B: int, N: int) -> None:
        z = lambda *s: torch.zeros(*s, device=self.device)  # noqa: E731
        self.x, self.y, self.z, self.phi, self.r = z(B, N), z(B, N), z(B, N), z(B, N), z(B, N)
        self.xf, self.yf = z(B, N), z(B, N)
        self.a_prev, self.d_prev = z(B, N), z(B, N)
        self.min_sep = z(B, N)  # m, running minimum distance to the nearest other aircraft
        self.pair_hit = torch.zeros(B, N, N, dtype=torch.bool, device=self.device)
        self.out = torch.zeros(B, N, dtype=torch.bool, device=self.device)
        self.t = torch.zeros(B, dtype=torch.long, device=self.device)  # decisions taken

    def _set_seed(self, seed: int | None) -> None:
        self.rng.manual_seed(0 if seed is None else int(seed))

    # ------------------------------------------------------------------ scenario
    def sample_scenario(self, mask: torch.Tensor | None = None) -> dict:
        """Draw initial conditions, targets and wind fields for the clusters in mask (all by default),
        as a dict of [B, ...] tensors (entries of clusters outside mask are unspecified)."""
        B = self.batch_size[0]
        mask = torch.ones(B, dtype=torch.bool, device=self.device) if mask is None else mask
        scn = scenario.sample(self.cfg, self.wind_cfg, int(mask.sum()), self.rng, self.device)
        full = {k: torch.zeros(B, self.n_agents, device=self.device) for k in scn}
        for k, v in scn.items():
            full[k][mask] = v
        # draw into the live field (it holds the parameter tensors), copy the draw out, then put the
        # current field back: sampling must not change the wind of the episode in progress
        current = {k: v.clone() for k, v in self.wind.params().items()}
        self.wind.sample(mask, self.rng)
        full.update({"wind_" + k: v.clone() for k, v in self.wind.params().items()})
        self.wind.load(current)
        return full

    def load_scenario(self, scn: dict, mask: torch.Tensor | None = None) -> TensorDictBase:
        """Set the clusters in mask (all by default) to the initial state of scenario `scn`
        (as returned by sample_scenario, or sliced from one) and return the reset observation."""
        B = self.batch_size[0]
        mask = torch.ones(B, dtype=torch.bool, device=self.device) if mask is None else mask
        self.wind.load({k[5:]: v for k, v in scn.items() if k.startswith("wind_")}, mask)
        self.x[mask], self.y[mask], self.phi[mask] = scn["x0"][mask], scn["y0"][mask], scn["phi0"][mask]
        self.xf[mask], self.yf[mask] = scn["xf"][mask], scn["yf"][mask]
        self.z[mask] = self.cfg.z0
        self.r[mask] = 0.0
        self.a_prev[mask] = 0.0
        self.t[mask] = 0
        dist_km = reward.horizontal_distance_km(self.x, self.y, self.xf, self.yf)
        d = reward.path_error_km(self.z, dist_km, self.cfg.v_xy, self.cfg.v_z)
        self.d_prev[mask] = d[mask]
        sep = self._separation()[0]  # N == 1: inf
        self.min_sep[mask] = sep[mask]
        self.pair_hit[mask] = False
        self.out[mask] = False
        if self.recording is not None and bool(mask.all()):
            self.recording = []
            self._record(torch.zeros_like(self.x))
        zero = torch.zeros(B, self.n_agents, device=self.device)
        terms = {"r_d": zero, "r_u": zero, "r_f": zero, "r_a": zero}
        return self._pack(self._outputs(terms, dist_km, d, zero.bool()), with_reward=False)

    # ------------------------------------------------------------------ TorchRL hooks
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None
        if tensordict is not None:
            root = tensordict.get("_reset", None)
            nested = tensordict.get(("agents", "_reset"), None)
            if root is not None:
                mask = root.reshape(self.batch_size[0], -1).any(-1)
            if nested is not None:
                m = nested.reshape(self.batch_size[0], -1).any(-1)
                mask = m if mask is None else (mask | m)
        if mask is None:
            mask = torch.ones(self.batch_size[0], dtype=torch.bool, device=self.device)
        scn = self.sample_scenario(mask)
        return self.load_scenario(scn, mask)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        B, N = self.batch_size[0], self.n_agents
        a = tensordict.get(("agents", "action"))
        if a.shape != (B, N, 1):
            raise ValueError(f"('agents', 'action') has shape {tuple(a.shape)}; expected {(B, N, 1)} "
                             f"(clusters, agents, 1) with values in [-1, 1]")
        a = a.squeeze(-1).to(self.x.dtype).clamp(-1.0, 1.0)
        out = self._advance(a)
        if self.recording is not None:
            self._record(a)
        return self._pack(out, with_reward=True)

    def _advance_impl(self, a: torch.Tensor) -> dict:
        """One decision for every aircraft of every cluster: Eq. 1, the reward terms, the next
        observation. Pure tensor code (compiled as one graph with env.compile=true)."""
        c, rc = self.cfg, self.reward_cfg
        B, N = self.batch_size[0], self.n_agents
        u = a * c.u_max  # rad/s^2
        t0 = (self.t.to(self.x.dtype) * c.dt).unsqueeze(-1)  # s, [B, 1]
        self.x, self.y, self.phi, self.r = dynamics.step(
            self.x, self.y, self.phi, self.r, u, t0, c.dt, int(c.substeps), c.v_xy, self.r_max, self.wind)
        self.phi = dynamics.wrap_angle(self.phi)
        self.t = self.t + 1
        self.z = (c.z0 - c.v_z * c.dt * self.t.to(self.x.dtype)).clamp_min(0.0).unsqueeze(-1).expand(B, N).clone()
        done = (self.t >= self.max_steps).unsqueeze(-1).expand(B, N)

        dist_km = reward.horizontal_distance_km(self.x, self.y, self.xf, self.yf)  # Eq. 4
        d = reward.path_error_km(self.z, dist_km, c.v_xy, c.v_z)  # Eq. 5
        r_d = reward.path_reward(d, self.d_prev, rc)  # Eq. 6
        r_u = reward.control_reward(a, self.a_prev)  # Eq. 7
        r_f = torch.where(done, reward.terminal_reward(dist_km, rc), torch.zeros_like(d))  # Eqs. 9-10
        sep, close = self._separation()
        outside = (self.x < 0) | (self.x > c.space_x) | (self.y < 0) | (self.y > c.space_y)
        r_a = reward.safety_penalty(close.any(-1), outside, rc)
        self.min_sep = torch.minimum(self.min_sep, sep)
        self.pair_hit = self.pair_hit | close
        self.out = self.out | outside
        self.d_prev, self.a_prev = d, a
        total = rc.K1 * r_d + rc.K2 * r_u + r_f + r_a  # Eq. 8 plus r_f and r_a
        return self._outputs({"r_d": r_d, "r_u": r_u, "r_f": r_f, "r_a": r_a}, dist_km, d, done, total)

    # ------------------------------------------------------------------ helpers
    def _separation(self):
        """m: distance of each aircraft to its nearest neighbour [B, N]; pairs closer than the
        collision radius [B, N, N]. Caches the pair distances (m, inf on the diagonal) for the
        observation of the same state."""
        dx = self.x.unsqueeze(-1) - self.x.unsqueeze(-2)
        dy = self.y.unsqueeze(-1) - self.y.unsqueeze(-2)
        eye = torch.eye(self.n_agents, dtype=torch.bool, device=self.device)
        self._pd = torch.sqrt(dx * dx + dy * dy).masked_fill(eye, float("inf"))
        return self._pd.amin(-1), self._pd < self.cfg.collision_radius

    def _ground_velocity(self):
        wx, wy = self.wind(self.x, self.y, (self.t.to(self.x.dtype) * self.cfg.dt).unsqueeze(-1))
        return self.cfg.v_xy * torch.cos(self.phi) + wx, self.cfg.v_xy * torch.sin(self.phi) + wy, wx, wy

    def _observation(self, dist_km) -> torch.Tensor:
        c = self.cfg
        B, N = self.batch_size[0], self.n_agents
        v = c.v_xy
        cphi, sphi = torch.cos(self.phi), torch.sin(self.phi)
        gvx, gvy, wx, wy = self._ground_velocity()
        t_go = self.z / c.v_z  # s, Eq. 3
        path_left = t_go * v  # m
        total = v * c.t_f
        dx, dy = self.xf - self.x, self.yf - self.y
        dist = dist_km * 1000.0

        los = torch.atan2(dy, dx) - self.phi
        # scalar features [B, N], stacked once, in the order of observation_layout
        f = [self.x / c.space_x * 2 - 1, self.y / c.space_y * 2 - 1, self.z / c.z0,
             cphi, sphi, torch.full_like(self.x, c.v_z / v),
             self.xf / c.space_x * 2 - 1, self.yf / c.space_y * 2 - 1, self.r / self.r_max,
             gvx / v, gvy / v,
             (cphi * dx + sphi * dy) / total, (-sphi * dx + cphi * dy) / total,  # target in the body frame
             dist / total, torch.cos(los), torch.sin(los),
             (path_left - dist) / EXCESS_SCALE, t_go / c.t_f, self.a_prev]
        if c.wind_cue:
            # wind estimate from onboard sensing: ground velocity minus air velocity
            ex, ey = gvx - v * cphi, gvy - v * sphi
            ax, ay = dx - ex * t_go, dy - ey * t_go  # aim point that cancels the estimated drift
            f += [ex / WIND_SCALE, ey / WIND_SCALE, (cphi * ax + sphi * ay) / total, (-sphi * ax + cphi * ay) / total,
                  (path_left - torch.sqrt(ax * ax + ay * ay)) / EXCESS_SCALE]
        k = int(c.neighbors)
        if k > 0:
            # k nearest neighbours by k rounds of min (cheaper than topk for k << N on CPU)
            pd = self._pd.clone()
            nd, idx = [], []
            for _ in range(k):  # over neighbour slots (k is small), not over aircraft
                val, arg = pd.min(-1, keepdim=True)
                nd.append(val.squeeze(-1))
                idx.append(arg)
                pd.scatter_(-1, arg, float("inf"))
            idx = torch.cat(idx, -1)  # [B, N, k]
            gather = lambda t: torch.gather(t.unsqueeze(1).expand(B, N, N), 2, idx)  # noqa: E731
            rx, ry = gather(self.x) - self.x.unsqueeze(-1), gather(self.y) - self.y.unsqueeze(-1)
            rvx, rvy = gather(gvx) - gvx.unsqueeze(-1), gather(gvy) - gvy.unsqueeze(-1)
            cb, sb = cphi.unsqueeze(-1), sphi.unsqueeze(-1)
            bx, by = (cb * rx + sb * ry) / c.neighbor_scale, (-sb * rx + cb * ry) / c.neighbor_scale
            bvx, bvy = (cb * rvx + sb * rvy) / v, (-sb * rvx + cb * rvy) / v
            for j in range(k):
                f += [bx[..., j], by[..., j]]
            for j in range(k):
                f += [bvx[..., j], bvy[..., j]]
            f += [x / c.neighbor_scale for x in nd]
        # one stack on a new leading axis, viewed as [B, N, F]: far cheaper on CPU than
        # interleaving the features into the last axis
        return torch.stack(f, 0).movedim(0, -1)

    def _outputs(self, terms, dist_km, d, done, total=None) -> dict:
        info = dict(terms)
        info.update(distance_km=dist_km, path_error_km=d, min_separation_km=self.min_sep / 1000.0,
                    collisions=self.pair_hit.sum(-1).to(d.dtype), collided=self.pair_hit.any(-1).to(d.dtype),
                    out_of_area=self.out.to(d.dtype))
        out = {"info": {k: v.unsqueeze(-1) for k, v in info.items()}, "observation": self._observation(dist_km),
               "done": done.unsqueeze(-1)}
        if total is not None:
            out["reward"] = total.unsqueeze(-1)
        return out

    def _pack(self, out: dict, with_reward: bool) -> TensorDictBase:
        B, N = self.batch_size[0], self.n_agents
        done = out["done"]
        agents = {"observation": out["observation"], "info": TensorDict(out["info"], batch_size=(B, N)),
                  "done": done.clone(), "terminated": done.clone()}
        if with_reward:
            agents["reward"] = out["reward"]
        root_done = done.all(-2)
        return TensorDict({"agents": TensorDict(agents, batch_size=(B, N)), "done": root_done,
                           "terminated": root_done.clone()}, batch_size=(B,), device=self.device)

    def _record(self, a) -> None:
        gvx, gvy, wx, wy = self._ground_velocity()
        self.recording.append({
            "position": torch.stack([self.x, self.y, self.z], -1).cpu(), "heading": self.phi.cpu(),
            "yaw_rate": self.r.cpu(), "action": a.cpu(), "wind": torch.stack([wx, wy], -1).cpu()})

    def trajectory(self) -> dict:
        """Recorded steps stacked on a time axis: position [T+1, B, N, 3] (m), heading (rad),
        yaw_rate (rad/s), action (normalised; entry t is the action that led to state t, entry 0 is 0),
        wind [T+1, B, N, 2] (m/s, at each aircraft), target [B, N, 2] (m), dt (s)."""
        if self.recording is None:
            raise ConfigError("env.record=false: construct the env with env.record=true to keep trajectories")
        out = {k: torch.stack([s[k] for s in self.recording]) for k in self.recording[0]}
        out["target"] = torch.stack([self.xf, self.yf], -1).cpu()
        out["dt"] = self.cfg.dt
        return out

    def wind_grid(self, cluster: int, t: float, nx: int = 43, ny: int = 31):
        """Wind (m/s) of one cluster on a regular grid over the task space at time t (s), for plots."""
        gx = torch.linspace(0, self.cfg.space_x, nx, device=self.device)
        gy = torch.linspace(0, self.cfg.space_y, ny, device=self.device)
        X, Y = torch.meshgrid(gx, gy, indexing="xy")
        Xb = X.reshape(1, -1).expand(self.batch_size[0], -1)
        Yb = Y.reshape(1, -1).expand(self.batch_size[0], -1)
        wx, wy = self.wind(Xb, Yb, t)
        return X.cpu(), Y.cpu(), wx[cluster].reshape(ny, nx).cpu(), wy[cluster].reshape(ny, nx).cpu()
