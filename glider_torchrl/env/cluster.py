"""`GliderClusterEnv`: B independent clusters of N gliding aircraft as one batched TorchRL env.

Keys (B = clusters, N = aircraft):
    ("agents", "observation")  [B, N, obs_dim]  each aircraft's own onboard observation (env.observation)
    ("agents", "datalink")     [B, N, D]        every other aircraft's track and intent (with datalink=True)
    ("agents", "neighbor_index") [B, N, k]      which aircraft fill the observation's neighbour slots (critics)
    ("agents", "mission")      [B, N, M]        the cluster's broadcast state and target set (env.assignment
                                                != preassigned; read by the onboard allocation)
    ("agents", "action")       [B, N, 1]        normalised yaw acceleration in [-1, 1] (u = a u_max)
    ("agents", "reward")       [B, N, 1]        K1 r_d + K2 r_u + r_f + r_a (Eqs. 8, 10 and r_a)
    ("agents", "done"/"terminated") [B, N, 1]   True at t = t_f for every aircraft
    ("agents", "info", ...)    [B, N, 1]        reward terms and episode metrics, for logging
    "done"/"terminated"        [B, 1]

The env is the world: physics, reward and what each aircraft senses. The onboard layers that rewrite an
action before it is flown (geofence, planner switch) are TorchRL transforms around it (`glider_torchrl.onboard`),
as is the onboard target allocation (`glider_torchrl.mission`), which sets each aircraft's target through
`retarget`. With `lose=(k, t_s)` the world removes k aircraft of each cluster at t_s: from then on they are out
of every pair (no separation, no collision), parked out of range in every neighbour's observation and datalink,
and flagged lost in the broadcast.
Everything is tensor arithmetic over [B, N]: no Python loop over clusters or aircraft.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import EnvBase

from ..checks import ConfigError, from_mapping
from ..keys import ACTION, AGENTS
from ..sim import dynamics, scenario
from ..sim.config import ScenarioConfig, WindConfig
from ..sim.wind import WindField
from . import observation, reward
from .parts import closest_pairs, compile_step, loss_event, make_specs, pack, reset_mask, wind_key
from .recorder import Recorder
from .reward import RewardConfig

LOSS_SEED = 7_000_003  # offset of the lost aircraft's generator from the scenario seed
SUBSTEPS = 1  # RK4 substeps per decision: the heading turns <= 0.09 rad per step, one RK4 step is mm-accurate


class GliderClusterEnv(EnvBase):
    batch_locked = True

    def __init__(
        self,
        env: ScenarioConfig | dict | None = None,
        wind: WindConfig | dict | None = None,
        reward_cfg: RewardConfig | dict | None = None,
        device="cpu",
        seed: int | None = None,
        datalink: bool = False,
        lose: tuple[int, float] | None = None,
    ):
        """datalink: also emit ("agents", "datalink") (what the planner switch reads). lose: (k, t_s), k aircraft
        of each cluster, drawn per round from a generator of their own (the scenarios stay the seed's), are lost
        over the step that ends at or after t_s seconds."""
        self.cfg = from_mapping(ScenarioConfig, env or {}).validate().laid_out()
        self.wind_cfg = from_mapping(WindConfig, wind or {}).validate()
        self.reward_cfg = from_mapping(RewardConfig, reward_cfg or {}).validate()
        c = self.cfg
        self.n_agents = int(c.agents)
        B, N = int(c.clusters), self.n_agents
        super().__init__(batch_size=torch.Size([B]), device=torch.device(device))
        self.layout = observation.observation_layout(c)
        self.obs_dim = self.layout.width
        self.datalink = observation.datalink_layout(c) if datalink else None
        self.mission = observation.mission_layout(c) if c.assignment != "preassigned" else None
        self.lose = loss_event(lose, N, c.t_f)
        self.max_steps, self.r_max = c.steps, c.yaw_rate_max
        self.rng, self.loss_rng = torch.Generator(device=self.device), torch.Generator(device=self.device)
        self._set_seed(seed)
        self.wind = WindField(self.wind_cfg, B, self.device)
        scenario.path_window(c, self.wind_cfg)  # fails early on an empty geometry
        specs = make_specs(B, N, self.obs_dim, int(c.neighbors), self.datalink, self.device, self.mission)
        self.observation_spec, self.action_spec, self.reward_spec, self.done_spec = specs
        self._alloc_state(B, N)
        self.recording: Recorder | None = Recorder() if c.record else None
        # env.compile: fuse the whole step into one graph with torch.compile (one-off compile cost)
        self._advance = self._compile_advance if c.compile else self._advance_impl
        # a trial draw: fails at construction when the geometry leaves no reachable target
        scenario.sample(c, self.wind_cfg, min(B, 8), torch.Generator(self.device).manual_seed(12345), self.device)

    # ------------------------------------------------------------------ specs and state
    def _alloc_state(self, B: int, N: int) -> None:
        z = lambda *s: torch.zeros(*s, device=self.device)  # noqa: E731
        self.x, self.y, self.z, self.phi, self.r = z(B, N), z(B, N), z(B, N), z(B, N), z(B, N)
        self.xf, self.yf = z(B, N), z(B, N)  # m, each aircraft's current target
        self.targets = z(B, N, 2)  # m, the cluster's target set (preassigned: target i is aircraft i's)
        self.values = torch.tensor(self.cfg.values(), device=self.device).expand(B, N).clone()  # per set member
        self.target_index = torch.arange(N, device=self.device).expand(B, N).clone()  # which set member each flies to
        self.lost = torch.zeros(B, N, dtype=torch.bool, device=self.device)
        self.doomed = torch.zeros(B, N, dtype=torch.bool, device=self.device)  # lost at lose[1] s
        self.a_prev, self.d_prev = z(B, N), z(B, N)
        self.wind_mean = z(2, B, N)  # m/s, the sensed wind averaged over the decisions since launch
        self.min_sep = z(B, N)  # m, running minimum distance to the nearest other aircraft (over time)
        # pair matrices [other j, cluster b, aircraft i]: the others on the leading axis (fast reductions on CPU)
        self.pair_hit = torch.zeros(N, B, N, dtype=torch.bool, device=self.device)
        self._diag_inf = torch.zeros(N, 1, N, device=self.device)
        self._diag_inf[torch.arange(N), 0, torch.arange(N)] = float("inf")
        self._slot = torch.arange(N, device=self.device, dtype=torch.float32).view(N, 1, 1)  # float: amin slow on int
        self._wind_cache = None  # wind at the current state, reused as the first RK4 stage
        self.out = torch.zeros(B, N, dtype=torch.bool, device=self.device)
        self.t = torch.zeros(B, dtype=torch.long, device=self.device)  # decisions taken

    # ------------------------------------------------------------------ scenario
    def _set_seed(self, seed: int | None) -> None:
        self.rng.manual_seed(0 if seed is None else int(seed))
        self.loss_rng.manual_seed(LOSS_SEED + (0 if seed is None else int(seed)))

    def sample_scenario(self, mask: torch.Tensor | None = None) -> dict:
        """Draw initial conditions, targets and wind fields for the clusters in mask (all by default),
        as a dict of [B, ...] tensors (entries of clusters outside mask are unspecified)."""
        B = self.batch_size[0]
        mask = torch.ones(B, dtype=torch.bool, device=self.device) if mask is None else mask
        scn = scenario.sample(self.cfg, self.wind_cfg, int(mask.sum()), self.rng, self.device)
        full = {k: torch.zeros(B, self.n_agents, device=self.device) for k in scn}
        for k, v in scn.items():
            full[k][mask] = v
        full.update({"wind_" + k: v for k, v in self.wind.draw(mask, self.rng).items()})
        if self.mission is not None:  # a target set: the draw's targets in a random order (drawn last, so every
            order = torch.rand(int(mask.sum()), self.n_agents, generator=self.rng, device=self.device).argsort(-1)
            for k in ("xf", "yf"):  # mode sees the launches, targets and wind of env.assignment=preassigned)
                full[k][mask] = full[k][mask].gather(-1, order)
        return full

    def load_scenario(self, scn: dict, mask: torch.Tensor | None = None) -> TensorDictBase:
        """Set the clusters in mask (all by default) to the initial state of scenario `scn`
        (as returned by sample_scenario, or sliced from one) and return the reset observation."""
        B = self.batch_size[0]
        mask = torch.ones(B, dtype=torch.bool, device=self.device) if mask is None else mask
        self.wind.load({k[5:]: v for k, v in scn.items() if k.startswith("wind_")}, mask)
        self.x[mask], self.y[mask], self.phi[mask] = scn["x0"][mask], scn["y0"][mask], scn["phi0"][mask]
        self.xf[mask], self.yf[mask] = scn["xf"][mask], scn["yf"][mask]
        self.targets[mask] = torch.stack([scn["xf"], scn["yf"]], -1)[mask]
        self.target_index[mask] = torch.arange(self.n_agents, device=self.device)  # target i to aircraft i
        self.lost[mask] = False
        if self.lose is not None:  # k aircraft per cluster, uniformly
            draw = torch.rand(B, self.n_agents, generator=self.loss_rng, device=self.device)
            self.doomed[mask] = (draw.argsort(-1).argsort(-1) < self.lose[0])[mask]
        self.z[mask], self.r[mask], self.a_prev[mask], self.t[mask] = self.cfg.z0, 0.0, 0.0, 0
        dist_km = reward.horizontal_distance_km(self.x, self.y, self.xf, self.yf)
        d = reward.path_error_km(self.z, dist_km, self.cfg.v_xy, self.cfg.v_z)
        self.d_prev[mask] = d[mask]
        self.min_sep[mask] = self._separation()[0][mask]  # N == 1: inf
        self.pair_hit[:, mask], self.out[mask] = False, False
        if self.recording is not None and bool(mask.all()):
            self.recording = Recorder()
            self.recording.add(self, torch.zeros_like(self.x), self._wind_now())
        zero = torch.zeros(B, self.n_agents, device=self.device)
        terms = {"r_d": zero, "r_u": zero, "r_f": zero, "r_a": zero}
        wind = self._wind_now()
        self.wind_mean = torch.where(mask.view(1, B, 1), torch.stack(wind), self.wind_mean)  # launch: the first reading
        self._wind_cache = (wind_key(self.x, self.y, self.t, self.wind.version), wind)
        return self._pack(self._outputs(terms, dist_km, d, zero.bool(), wind=wind), with_reward=False)

    # ------------------------------------------------------------------ TorchRL hooks
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = reset_mask(tensordict, self.batch_size[0], self.device)
        return self.load_scenario(self.sample_scenario(mask), mask)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        B, N = self.batch_size[0], self.n_agents
        a = tensordict.get(ACTION)
        if a.shape != (B, N, 1):
            raise ValueError(
                f"('agents', 'action') has shape {tuple(a.shape)}; expected {(B, N, 1)} "
                f"(clusters, agents, 1) with values in [-1, 1]"
            )
        a = a.squeeze(-1).to(self.x.dtype).clamp(-1.0, 1.0)
        out, wind = self._advance(a, self._cached_wind())
        self._wind_cache = (wind_key(self.x, self.y, self.t, self.wind.version), wind)  # outside the compiled step
        if self.recording is not None:
            self.recording.add(self, a, wind)
        return self._pack(out, with_reward=True)

    def _advance_impl(self, a: torch.Tensor, wind_start) -> tuple[dict, tuple]:
        """One decision for every aircraft of every cluster: Eq. 1, the reward terms, the next
        observation; also returns the wind at the new state. Pure tensor code (compiled as one graph
        with env.compile=true). wind_start: the wind at the current state, or None to evaluate it."""
        c, rc = self.cfg, self.reward_cfg
        B, N = self.batch_size[0], self.n_agents
        if self.lose is not None:  # the loss takes effect over this step, from its start
            t_next = (self.t + 1).to(self.x.dtype) * c.dt
            self.lost = self.lost | (self.doomed & (t_next >= self.lose[1]).unsqueeze(-1))
        u = a * c.u_max  # rad/s^2
        t0 = (self.t.to(self.x.dtype) * c.dt).unsqueeze(-1)  # s, [B, 1]
        x0, y0 = self.x, self.y
        self.x, self.y, self.phi, self.r = dynamics.step(
            self.x,
            self.y,
            self.phi,
            self.r,
            u,
            t0,
            c.dt,
            SUBSTEPS,
            c.v_xy,
            self.r_max,
            self.wind,
            wind_start=wind_start,
        )
        self.phi = dynamics.wrap_angle(self.phi)
        self.t = self.t + 1
        self.z = (c.z0 - c.v_z * c.dt * self.t.to(self.x.dtype)).clamp_min(0.0).unsqueeze(-1).expand(B, N).clone()
        done = (self.t >= self.max_steps).unsqueeze(-1).expand(B, N)

        dist_km = reward.horizontal_distance_km(self.x, self.y, self.xf, self.yf)  # Eq. 4
        d = reward.path_error_km(self.z, dist_km, c.v_xy, c.v_z)  # Eq. 5
        r_d = reward.path_reward(d, self.d_prev, rc)  # Eq. 6
        r_u = reward.control_reward(a, self.a_prev)  # Eq. 7
        r_f = torch.where(done, reward.terminal_reward(dist_km, rc), torch.zeros_like(d))  # Eqs. 9-10
        sep, close = self._separation(x0, y0)
        outside = ((self.x - 0.5 * c.space_x).abs() > 0.5 * c.space_x) | (
            (self.y - 0.5 * c.space_y).abs() > 0.5 * c.space_y
        )
        outside = outside & ~self.lost
        r_a = reward.safety_penalty(sep < c.collision_radius, outside, rc)  # nearest closer than the radius
        self.min_sep = torch.minimum(self.min_sep, sep)
        self.pair_hit = self.pair_hit | close
        self.out = self.out | outside
        self.d_prev, self.a_prev = d, a
        total = rc.K1 * r_d + rc.K2 * r_u + r_f + r_a  # Eq. 8 plus r_f and r_a
        wind = self._wind_now()
        k = self.t.to(self.x.dtype).view(1, B, 1)  # decisions since launch: the mean of k + 1 readings
        self.wind_mean = self.wind_mean + (torch.stack(wind) - self.wind_mean) / (k + 1)
        terms = {"r_d": r_d, "r_u": r_u, "r_f": r_f, "r_a": r_a}
        return self._outputs(terms, dist_km, d, done, total, wind), wind

    # ------------------------------------------------------------------ helpers
    def _compile_advance(self, a, wind_start):
        out, self._advance = compile_step(self._advance_impl, a, wind_start)
        return out

    def _pack(self, out: dict, with_reward: bool) -> TensorDictBase:
        return pack(
            out,
            (self.batch_size[0], self.n_agents),
            self.device,
            self._neighbor_index if int(self.cfg.neighbors) > 0 else None,
            with_reward,
        )

    def _separation(self, x0=None, y0=None):
        """Nearest-neighbour distance [B, N] (m) and pairs inside the collision radius [N, B, N], over the
        step from (x0, y0) where given (`closest_pairs`); caches the current pair offsets for the observation."""
        self._rx, self._ry, self._pd, sep, close = closest_pairs(
            self.x, self.y, self._diag_inf, self.cfg.collision_radius, x0, y0, self.lost if self.lose else None
        )
        return sep, close

    def _cached_wind(self):
        """Wind (m/s) at the current positions and time, as last evaluated for the observation, or
        None when the state or the field changed since (tracked by the tensors' version counters)."""
        key = wind_key(self.x, self.y, self.t, self.wind.version)
        return self._wind_cache[1] if self._wind_cache is not None and self._wind_cache[0] == key else None

    def _wind_now(self):
        """Wind (m/s) at every aircraft's current position and time."""
        return self.wind(self.x, self.y, (self.t.to(self.x.dtype) * self.cfg.dt).unsqueeze(-1))

    def _outputs(self, terms, dist_km, d, done, total=None, wind=None) -> dict:
        info = dict(terms)
        collisions = self.pair_hit.sum(0).to(d.dtype)  # other aircraft met so far
        info.update(
            distance_km=dist_km,
            path_error_km=d,
            min_separation_km=self.min_sep / 1000.0,
            collisions=collisions,
            collided=(collisions > 0).to(d.dtype),
            out_of_area=self.out.to(d.dtype),
            lost=self.lost.to(d.dtype),
        )
        out = {
            "info": {k: v.unsqueeze(-1) for k, v in info.items()},
            "done": done.unsqueeze(-1),
            **self._observe(dist_km, wind),
        }
        if total is not None:
            out["reward"] = total.unsqueeze(-1)
        return out

    def _observe(self, dist_km, wind=None) -> dict:
        """What the aircraft sense and broadcast at the current state: observation, datalink, mission."""
        wx, wy = self._wind_now() if wind is None else wind
        cphi, sphi = torch.cos(self.phi), torch.sin(self.phi)  # once per step, for every feature
        wcx, wcy = (wx, wy) if self.cfg.wind_estimate == "sensed" else self.wind_mean.unbind(0)  # the wind cue
        s = dict(
            x=self.x,
            y=self.y,
            z=self.z,
            phi=self.phi,
            r=self.r,
            xf=self.xf,
            yf=self.yf,
            a_prev=self.a_prev,
            wcx=wcx,
            wcy=wcy,
            cphi=cphi,
            sphi=sphi,
            gvx=self.cfg.v_xy * cphi + wx,
            gvy=self.cfg.v_xy * sphi + wy,
            dist_km=dist_km,
        )
        pairs = dict(rx=self._rx, ry=self._ry, pd=self._pd, slot=self._slot)
        obs, self._neighbor_index = observation.encode(self.cfg, s, pairs, self.r_max)
        out = {"observation": obs}
        if self.datalink is not None:
            out["datalink"] = observation.encode_datalink(self.cfg, s, pairs, self.r_max)
        if self.mission is not None:
            out["mission"] = observation.encode_mission(
                self.cfg, dict(s, lost=self.lost, target=self.target_index, targets=self.targets, values=self.values)
            )
        return out

    def retarget(self, index: torch.Tensor) -> TensorDictBase:
        """The onboard allocation's command: aircraft i of cluster b flies to member index[b, i] of its cluster's
        target set from now on; Eq. 5's path error is re-measured to it (Eq. 6 rewards progress, not the
        switch). Returns the ("agents", ...) entries that change, info distance_km / path_error_km included."""
        if self.mission is None:
            raise ConfigError("env.assignment=preassigned has no target set to allocate; use random, launch or dynamic")
        B, N = self.batch_size[0], self.n_agents
        index = index.to(self.device).long()
        if index.shape != (B, N) or bool(((index < 0) | (index >= N)).any()):
            raise ValueError(f"target index has shape {tuple(index.shape)}; expected {(B, N)} with values in [0, {N})")
        self.target_index = index.clone()
        self.xf, self.yf = self.targets[..., 0].gather(1, index), self.targets[..., 1].gather(1, index)
        dist_km = reward.horizontal_distance_km(self.x, self.y, self.xf, self.yf)  # Eq. 4
        d = reward.path_error_km(self.z, dist_km, self.cfg.v_xy, self.cfg.v_z)  # Eq. 5
        self.d_prev = d
        if self.recording is not None:
            self.recording.retarget(self)
        agents = self._observe(dist_km, self._cached_wind())
        agents.update({"neighbor_index": self._neighbor_index} if int(self.cfg.neighbors) > 0 else {})
        agents["info"] = TensorDict(
            {"distance_km": dist_km.unsqueeze(-1), "path_error_km": d.unsqueeze(-1)}, batch_size=(B, N)
        )
        return TensorDict({AGENTS: TensorDict(agents, batch_size=(B, N))}, batch_size=(B,), device=self.device)

    def trajectory(self) -> dict:
        """The recorded steps (env.record=true) on a time axis: `Recorder.trajectory`."""
        if self.recording is None:
            raise ConfigError("env.record=false: construct the env with env.record=true to keep trajectories")
        return self.recording.trajectory(self)
